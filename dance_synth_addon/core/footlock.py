"""Foot lock: pin the ball of each foot while the model says it is in contact, with two-bone IK on the leg,
blended in and out so the pinned stretches join the free motion without pops. Also keeps the
ankles above the floor. Works on one take: local_rot (T, J, 4), root_pos (T, 3).
"""
import math

import numpy as np

from . import quat
from .melody import running_max
from .skeleton import fk, fk_update

BLEND_FRAMES = 4
MAX_GAP_FRAMES = 2
MIN_CONTACT_FRAMES = 3
SWING_CLEARANCE = 0.025    # m: a swinging foot's toes stay this far over the floor (see lock_feet)
LIFT_PASSES = 3
STEEP_DEG = (50.0, 80.0)   # a foot pointing this far down rises instead of pitching (lock_feet)
RISE_EASE_FRAMES = 3       # a rise eased in and out over +-3 frames (it starts where the toes meet the floor)
THIGH_FREE = math.radians(45.0)   # a thigh turning further in a frame is a snap (knee_turns avoids it)
SOFT_REACH = 0.02          # the last 2 % of a leg's reach approached exponentially, never reached:
                           # at full stretch a pinned knee swung with every mm of its goal (87 % of
                           # the lock's knee spikes over 20 m/s^2 inside pins, waltz and rumba)


def _bend(h, thigh, shin):
    """The signed angle (N,) from the thigh to the shin about the hinge h (unit, (N, 3))."""
    return np.arctan2(np.sum(h * np.cross(thigh, shin), axis=-1), np.sum(thigh * shin, axis=-1))


class HingeLeg:
    """A leg a-b-c (hip, knee, ankle; (N, 3)) seen from its knee hinge (N, 3 world axes): the
    geometry hinge IK solves on, once per leg for every target (solve) and for the input's own
    bend (bend_in)."""

    def __init__(self, a, b, c, hinge):
        self.a = a
        self.h = h = hinge / np.maximum(np.linalg.norm(hinge, axis=-1, keepdims=True), 1e-12)
        self.u, w = a - b, c - b
        self.w_par = np.sum(w * h, axis=-1, keepdims=True) * h
        self.w_perp = w - self.w_par
        self.w_side = np.cross(h, self.w_perp)
        self.P, Q, R = (np.sum(self.u * x, axis=-1) for x in (self.w_par, self.w_perp, self.w_side))
        self.lu, self.lw = np.linalg.norm(self.u, axis=-1), np.linalg.norm(w, axis=-1)
        self.M = np.maximum(np.hypot(Q, R), 1e-12)
        self.phi = np.arctan2(R, Q)
        self.bend_in = _bend(h, -self.u, w)
        # the hip-ankle distance at the hinge's full stretch (soft solves ease towards it)
        self.reach = np.sqrt(np.maximum(self.lu ** 2 + self.lw ** 2 - 2.0 * (self.P - self.M), 1e-4))

    def solve(self, t, eps=1e-4, soft=0.0):
        """The knee turns about the hinge that bring the hip-ankle distance to |t - a| (clipped to
        the reachable): both solutions, (theta (N, 2), the bend each gives (N, 2)). The knee bends
        about its own hinge only, never sideways; the thigh then turns the ankle onto t (_reach).
        soft: over the last `soft` of the hinge's reach the distance is eased towards it
        (soft_distance), so a target at or past full stretch leaves the knee a little bent."""
        L = np.linalg.norm(t - self.a, axis=-1)
        if soft > 0:
            L = soft_distance(L, self.reach, soft)
        L = np.clip(L, eps, self.lu + self.lw - eps)
        K = 0.5 * (self.lu ** 2 + self.lw ** 2 - L ** 2)        # u . w(theta) that gives the distance L
        gamma = np.arccos(np.clip((K - self.P) / self.M, -1.0, 1.0))
        theta = np.stack([self.phi + gamma, self.phi - gamma], axis=-1)
        theta = np.arctan2(np.sin(theta), np.cos(theta))
        bends = []
        for k in range(2):
            ct, st = np.cos(theta[:, k])[:, None], np.sin(theta[:, k])[:, None]
            bends.append(_bend(self.h, -self.u, self.w_par + ct * self.w_perp + st * self.w_side))
        return theta, np.stack(bends, axis=-1)


def soft_distance(L, reach, soft):
    """Hip-ankle distance L eased over the last `soft` of `reach`: unchanged below reach (1 - soft),
    then reach - soft reach exp(-(L - start) / (soft reach)), continuous in value and slope."""
    band = soft * reach
    start = reach - band
    return np.where(L > start, start + band * (1.0 - np.exp(-np.maximum(L - start, 0.0) / band)), L)


def _wrap(x):
    return (x + math.pi) % (2 * math.pi) - math.pi


def _thigh_after(leg, theta, target):
    """(T, 3) unit thigh directions after turning the knee by theta (T,) about the hinge and then
    the thigh by the least rotation that points the leg at target (T, 3): where _reach puts it."""
    c_turned = quat.rotate(quat.from_axis_angle(leg.h, theta), leg.w_par + leg.w_perp)
    hip_to_ankle = c_turned - leg.u                       # b + R w - a, with a - b = u
    thigh = quat.rotate(quat.between(hip_to_ankle, target - leg.a), -leg.u)
    return thigh / np.maximum(np.linalg.norm(thigh, axis=-1, keepdims=True), 1e-12)


def knee_turns(leg, c, goal, need):
    """(T,) knee turn about the hinge of leg (a HingeLeg, c its ankles) per frame (0 where the leg
    is left as it is), choosing of its two solutions the one nearest the last frame's: by its bend,
    and, where one would turn the thigh more than THIGH_FREE in the frame, by that too (so a
    straight knee still bends to the hinge's side at a tie). (Two-bone IK in the
    leg's own bend plane keeps the input's side; where the input's knee is near straight while
    the ankle is pinned far from where the input put it, that plane and side swing with the
    input's small bend, and the IK's whole bend with them: measured 40 degrees one way, 44 the
    other in the next frame, rumba. The thigh counts too: a knee folded past 180 degrees, its
    ankle a few cm from the hip, has a solution whose bend is the nearest but whose thigh points
    the other way: measured 151 degrees in a frame, a modern kick.) After a pin, a knee left on
    the other solution stays on it (IK onto its own ankle) until the input's own is the nearer."""
    theta, bends = leg.solve(goal, soft=SOFT_REACH)
    theta_own, bends_own = leg.solve(c)
    in_bend = leg.bend_in
    out = np.zeros(len(c))
    # the other solution onto its own ankle (not the zero turn), for the frames after a pin
    pick = np.abs(theta_own[:, 0]) < np.abs(theta_own[:, 1])
    other_t = np.where(pick, theta_own[:, 1], theta_own[:, 0])
    other_b = np.where(pick, bends_own[:, 1], bends_own[:, 0])
    T0, T1 = (_thigh_after(leg, theta[:, k], goal) for k in (0, 1))
    own_thigh = -leg.u / np.maximum(np.linalg.norm(leg.u, axis=-1, keepdims=True), 1e-12)
    other_thigh = _thigh_after(leg, other_t, c)

    # the bend decides; only where its pick would turn the thigh past THIGH_FREE are both costs
    # weighed in full (the same choice as weighing them always: the other's cost is no lower)
    th, bd, ot, ob = theta.tolist(), bends.tolist(), other_t.tolist(), other_b.tolist()
    cos_free = math.cos(THIGH_FREE)

    def past(x, t, p):              # radians past THIGH_FREE the thigh x[t] turns from p = (array, frame)
        d = float(np.dot(x[t], p[0][p[1]]))
        return 0.0 if d >= cos_free else math.acos(max(-1.0, d)) - THIGH_FREE

    def choose(ca, cb, xa, xb, t, p):   # True: candidate a (bend costs ca, cb; thighs xa[t], xb[t])
        if ca <= cb:
            pa = past(xa, t, p)
            return pa == 0.0 or ca + pa <= cb + past(xb, t, p)
        pb = past(xb, t, p)
        return pb != 0.0 and ca + past(xa, t, p) <= cb + pb

    prev, prev_th, tail = float(in_bend[0]), (own_thigh, 0), False     # prev_th: (array, frame)
    for t, (nt, bi) in enumerate(zip(need.tolist(), in_bend.tolist())):
        if nt:
            (b0, b1), (t0, t1) = bd[t], th[t]
            if choose(abs(_wrap(b0 - prev)), abs(_wrap(b1 - prev)), T0, T1, t, prev_th):
                out[t], prev, prev_th = t0, b0, (T0, t)
            else:
                out[t], prev, prev_th = t1, b1, (T1, t)
            tail = abs(_wrap(prev - bi)) > 1e-3
        elif tail:
            c_other, c_own = abs(_wrap(ob[t] - prev)), abs(_wrap(bi - prev))
            if not choose(c_own, c_other, own_thigh, other_thigh, t, prev_th):     # the other, strictly nearer
                out[t], prev, prev_th = ot[t], ob[t], (other_thigh, t)
            else:
                tail, prev, prev_th = False, bi, (own_thigh, t)
        else:
            prev, prev_th = bi, (own_thigh, t)
    return out


def contact_segments(c, min_len=MIN_CONTACT_FRAMES, max_gap=MAX_GAP_FRAMES):
    """(T,) 0/1 -> list of (start, end_exclusive) runs of 1 at least min_len long, after gaps of at
    most max_gap frames inside a contact are closed (a label that drops for a frame or two would
    release the foot and pin it again elsewhere)."""
    c = np.asarray(c) > 0.5
    if max_gap > 0:
        on = np.flatnonzero(c)
        c = c.copy()
        for a, b in zip(on[:-1], on[1:]):
            if 1 < b - a <= max_gap + 1:
                c[a:b] = True
    out, t, T = [], 0, len(c)
    while t < T:
        if c[t]:
            s = t
            while t < T and c[t]:
                t += 1
            if t - s >= min_len:
                out.append((s, t))
        else:
            t += 1
    return out


def leg_chains(skel):
    """(hip, knee, ankle, toe) joint indices of the left and right legs of the dance skeleton."""
    return [tuple(skel.index[side + n] for n in ("UpLeg", "Leg", "Foot", "Toe")) for side in ("Left", "Right")]


def _ramps(T, segments):
    """Per contact segment its pin weight (T,): 1 in the contact, easing to 0 over BLEND_FRAMES
    before and after it (smoothstep: a linear ease starts and stops the foot in a frame, which put
    7-15 Hz power into the legs)."""
    out = []
    for s, e in segments:
        w = np.zeros(T)
        w[s:e] = 1.0
        for k in range(1, BLEND_FRAMES + 1):
            v = 1.0 - k / (BLEND_FRAMES + 1)
            v = v * v * (3.0 - 2.0 * v)
            for f in (s - k, e - 1 + k):
                if 0 <= f < T:
                    w[f] = max(w[f], v)
        out.append(w)
    return out


def _pinned_goal(ankle, segments, plant=None, pin=1.0, glide=None):
    """Path (T, 3) of the pinned point (ball of the foot, or ankle) -> (goal (T, 3), weight (T,)):
    where it should be, and how pinned it is (the largest of the segments' ramps). On its pin (its
    mean position over the contact) during a contact,
    and eased between its own path and the pins around it: where the ease-out of one contact meets
    the ease-in of the next, both pull by their weights (normalised when they sum over 1), so the
    goal never jumps from one pin to the other in a frame. plant (T,): the point's height with the
    foot's lowest point on the floor (in its pose of that frame); a pin over the highest of those in
    its contact comes down to it, so a planted foot touches the floor instead of hovering.
    pin < 1: the goal keeps 1 - pin of the point's own horizontal path about its pin (a glide).
    glide: None, or a path (T, 3) whose horizontal motion about its mean over each contact the pin
    follows (held at the contact's ends while easing): a retarget target gliding as its dance does."""
    T = len(ankle)
    pull = np.zeros_like(ankle)
    wsum = np.zeros(T)
    weight = np.zeros(T)
    inside = np.zeros(T, bool)
    goal = ankle.copy()
    frames = np.arange(T)
    for (s, e), w in zip(segments, _ramps(T, segments)):
        p = ankle[s:e].mean(axis=0)
        if plant is not None:
            p[1] = min(p[1], plant[s:e].max())
        if glide is None:
            at = np.broadcast_to(p, ankle.shape)
        else:
            off = glide[np.clip(frames, s, e - 1)] - glide[s:e].mean(axis=0)
            off[:, 1] = 0.0
            at = p + off
        pull += w[:, None] * (at - ankle)
        wsum += w
        np.maximum(weight, w, out=weight)
        goal[s:e] = at[s:e]
        inside[s:e] = True
    eased = ankle + pull / np.maximum(wsum, 1.0)[:, None]
    goal = np.where(inside[:, None], goal, eased)
    if pin < 1.0:
        goal[:, [0, 2]] = ankle[:, [0, 2]] + pin * (goal[:, [0, 2]] - ankle[:, [0, 2]])
    return goal, weight


def lock_feet(skel, local_rot, root_pos, contacts, floor=0.0, legs=None, hinges=None, clearance=SWING_CLEARANCE,
              pin=1.0, glides=None):
    """Pin feet during contacts; returns a new local_rot (root path unchanged).

    legs: [(hip, knee, ankle, toe or None)] per contact column (default: the dance skeleton's);
    hinges: per leg (T, 3) world knee bend axes for straight legs (default: the dance skeleton's
    knee axis, -X of the knee frame); clearance: toe height kept over the floor while a foot is not
    in contact (0: toes only kept above the floor); pin: how much of the model's own horizontal
    glide of a foot in contact the pin takes out (1: none left; the weights' sampling.pin_strength
    per style, training/calibrate.py), the foot planted on the floor either way; glides: None, or
    per leg a path (T, 3) of its pinned point (the toe, or the ankle of a leg without one) whose
    horizontal motion in contact the pin follows (_pinned_goal). Works on any Skeleton (a retarget
    target in rest-relative form too).
    """
    rot = np.array(local_rot, copy=True)
    T = rot.shape[0]
    pos, grot = fk(skel, rot, root_pos)
    rest = skel.rest_positions()
    legs = legs or leg_chains(skel)
    for ci, (hip, knee, ankle, toe) in enumerate(legs):
        low = rest[ankle, 1] if toe is None else min(rest[toe, 1], rest[ankle, 1])
        ankle_min = floor + (rest[ankle, 1] - low)  # ankle height when the foot is flat
        # pin the ball of the foot (the toe joint), the ankle following the foot's own turn: a
        # foot that pivots or lifts its heel keeps its ball in place (pinning the ankle swung the
        # toes round it: salsa skating 0.018-0.045 m/s -> 0.008-0.019); a pin hovering over the
        # floor comes down onto it (plant)
        segs = contact_segments(contacts[:, ci])
        glide = None if glides is None else glides[ci]
        if toe is None:
            goal, weight = _pinned_goal(pos[:, ankle], segs, np.full(T, ankle_min), pin, glide)
        else:
            lowest = np.minimum(_toe_low(skel, pos, grot, toe)[0], pos[:, ankle, 1])
            ball, weight = _pinned_goal(pos[:, toe], segs, floor + pos[:, toe, 1] - lowest, pin, glide)
            goal = ball + (pos[:, ankle] - pos[:, toe])
        goal[:, 1] = np.maximum(goal[:, 1], ankle_min)
        need = np.linalg.norm(goal - pos[:, ankle], axis=-1) > 1e-5
        if np.any(need):    # IK where pinned or under the floor; the toe lift below runs anyway
            _reach(skel, rot, pos, grot, (hip, knee, ankle), goal, need,
                   hinges[ci] if hinges is not None else None)
        if toe is not None:
            # a foot off the floor keeps its toes SWING_CLEARANCE up (eased to 0 around contacts):
            # measured, swing feet brushing the floor made most of the sliding (4-16x the real dances')
            lift_floor = floor + clearance * (1.0 - weight)
            # a free foot under that floor, or one pointing down into it, rises whole with its leg,
            # keeping its own turn: the deficit is continuous in time, while pitching a foot that
            # points down flips its toes from one side to the other as they pass under the ankle
            # (measured: 121 degrees in a frame, rumba); a pinned, flatter foot pitches (below)
            low, tip = _toe_low(skel, pos, grot, toe)
            share = 1.0 - weight * (1.0 - _steepness(pos[:, ankle], pos[:, toe], tip))
            rise = _envelope(np.maximum(lift_floor - low, 0.0)) * share
            up = rise > 1e-5
            if np.any(up):
                goal = pos[:, ankle].copy()
                goal[:, 1] += rise
                _reach(skel, rot, pos, grot, (hip, knee, ankle), goal, up,
                       hinges[ci] if hinges is not None else None)
            for _ in range(LIFT_PASSES):    # lifting the lower of toe and tip can leave the other under
                lifted = _lift_toes(skel, rot, pos, grot, ankle, toe, lift_floor)
                if lifted is rot:
                    break
                rot = lifted
                fk_update(skel, rot, pos, grot, hip)
    return quat.continuity(rot, axis=0)


def _reach(skel, rot, pos, grot, leg, goal, need, hinge=None):
    """IK of leg (hip, knee, ankle) onto goal where `need`: the knee turned about its hinge
    (knee_turns), then the thigh by the least rotation that points the leg at the goal, the foot
    keeping its world orientation (so the toes stay where they were); rot, pos, grot updated in
    place."""
    hip, knee, ankle = leg
    if hinge is None:   # the dance skeleton's knees bend about -X of the knee frame
        hinge = quat.rotate(grot[:, knee], np.broadcast_to([-1.0, 0.0, 0.0], pos[:, knee].shape))
    a, b, c = pos[:, hip], pos[:, knee], pos[:, ankle]
    leg_h = HingeLeg(a, b, c, hinge)
    turn = knee_turns(leg_h, c, goal, need)
    act = need | (turn != 0.0)
    if not np.any(act):
        return
    ankle_world = grot[:, ankle].copy()
    q_knee = quat.from_axis_angle(leg_h.h[act], turn[act])
    c_new = b[act] + quat.rotate(q_knee, c[act] - b[act])
    g = np.where(need[act, None], goal[act], c[act])
    q_hip = quat.between(c_new - a[act], g - a[act])
    hip_world = quat.mul(q_hip, grot[act, hip])
    knee_world = quat.mul(q_hip, quat.mul(q_knee, grot[act, knee]))
    parent = skel.parents[hip]
    p_world = grot[act, parent] if parent >= 0 else np.broadcast_to([1.0, 0.0, 0.0, 0.0], hip_world.shape)
    rot[act, hip] = quat.normalize(quat.mul(quat.inv(p_world), hip_world))
    # the knee's parent (the thigh, or a bone between) turns with the thigh
    knee_parent = quat.mul(q_hip, grot[act, skel.parents[knee]])
    rot[act, knee] = quat.normalize(quat.mul(quat.inv(knee_parent), knee_world))
    fk_update(skel, rot, pos, grot, hip)
    rot[act, ankle] = quat.mul(quat.inv(grot[act, skel.parents[ankle]]), ankle_world[act])
    fk_update(skel, rot, pos, grot, hip)


def _toe_low(skel, pos, grot, toe):
    """-> (height (T,) of the lower of the toe joint and its tip, tip (T, 3) or 0.0 without one)."""
    name = skel.names[toe]
    tip = pos[:, toe] + (quat.rotate(grot[:, toe], np.broadcast_to(skel.tips[name], pos[:, toe].shape))
                         if name in skel.tips else 0.0)
    return np.minimum(pos[:, toe, 1], tip[:, 1] if np.ndim(tip) else pos[:, toe, 1]), tip


def _far(toe, tip):
    """(T, 3) the lower of the toe joint and its tip (tip 0.0: the joint)."""
    return np.where((tip[:, 1] < toe[:, 1])[:, None], tip, toe) if np.ndim(tip) else toe


def _envelope(x, k=RISE_EASE_FRAMES):
    """A smooth upper envelope of x (T,): its running max over +-k frames, averaged over +-k with
    triangle weights (each average is over maxima that hold x there, so it never falls below x)."""
    if k <= 0 or not np.any(x > 0):
        return x
    T = len(x)
    mx = running_max(x, k)
    w = (k + 1.0 - np.abs(np.arange(-k, k + 1))) / (k + 1.0) ** 2
    pad = np.pad(mx, k, mode="edge")
    return np.sum(np.stack([pad[i:i + T] for i in range(2 * k + 1)]) * w[:, None], axis=0)


def _steepness(ankle, toe, tip):
    """(T,) 0 for a foot (ankle to the lower of toe and tip) pointing STEEP_DEG[0] or less below
    the horizontal, 1 from STEEP_DEG[1] down, smoothstep between."""
    v = _far(toe, tip) - ankle
    down = -v[:, 1] / np.maximum(np.linalg.norm(v, axis=-1), 1e-9)
    lo, hi = np.sin(np.radians(STEEP_DEG))
    x = np.clip((down - lo) / (hi - lo), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _lift_toes(skel, rot, pos, grot, ankle, toe, floor):
    """Pitch the foot up where its toe (joint or tip) would go below the floor (a height, or one per
    frame); pos/grot the world pose of rot."""
    low, tip = _toe_low(skel, pos, grot, toe)
    floor = np.broadcast_to(np.asarray(floor, np.float64), low.shape)
    bad = low < floor - 1e-4
    if not np.any(bad):
        return rot
    v = _far(pos[:, toe], tip)[bad] - pos[bad, ankle]
    L = np.linalg.norm(v, axis=-1)
    want_y = np.clip(floor[bad] - pos[bad, ankle, 1], -L, L)
    horiz = v * np.array([1.0, 0.0, 1.0])
    hn = np.linalg.norm(horiz, axis=-1, keepdims=True)
    horiz = np.where(hn > 1e-9, horiz / np.maximum(hn, 1e-9), np.array([0.0, 0.0, 1.0]))
    v2 = horiz * np.sqrt(np.maximum(L ** 2 - want_y ** 2, 0.0))[:, None]
    v2[:, 1] = want_y
    lift = quat.between(v, v2)
    world = quat.mul(lift, grot[bad, ankle])
    out = rot.copy()
    out[bad, ankle] = quat.mul(quat.inv(grot[bad, skel.parents[ankle]]), world)
    return out


def foot_skate(skel, local_rot, root_pos, contacts, fps, ankles=None):
    """Mean horizontal ankle speed (m/s) over contact frames: lower means less sliding."""
    pos, _ = fk(skel, local_rot, root_pos)
    speeds = []
    ankles = ankles or [skel.index["LeftFoot"], skel.index["RightFoot"]]
    for ci, j in enumerate(ankles):
        v = np.zeros(len(pos))
        v[1:] = np.linalg.norm(np.diff(pos[:, j, [0, 2]], axis=0), axis=-1) * fps
        m = contacts[:, ci] > 0.5
        if m.any():
            speeds.append(v[m])
    return float(np.concatenate(speeds).mean()) if speeds else 0.0
