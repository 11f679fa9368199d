"""Foot lock: pin the ball of each foot while the model says it is in contact, with two-bone IK on the leg,
blended in and out so the pinned stretches join the free motion without pops. Also keeps the
ankles above the floor. Works on one take: local_rot (T, J, 4), root_pos (T, 3).
"""
import numpy as np

from . import quat
from .skeleton import fk, fk_update

BLEND_FRAMES = 4
MAX_GAP_FRAMES = 2
MIN_CONTACT_FRAMES = 3
SWING_CLEARANCE = 0.025    # m: a swinging foot's toes stay this far over the floor (see lock_feet)
LIFT_PASSES = 3


def two_bone_ik(a, b, c, t, a_gr, b_gr, a_lr, b_lr, hinge=None, eps=1e-4):
    """Rotate the chain a-b-c (hip, knee, ankle) so c reaches t. Arrays (N, 3) / (N, 4).

    a_gr/b_gr world rotations of a and b, a_lr/b_lr their local rotations; hinge (N, 3) is the
    bend axis to use where the limb is straight (cross(c - a, b - a) of a correctly bent limb).
    Returns new a_lr, b_lr.
    """
    def n(v):
        return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)

    def angle(u, v):
        return np.arccos(np.clip(np.sum(n(u) * n(v), axis=-1), -1.0, 1.0))

    lab = np.linalg.norm(b - a, axis=-1)
    lcb = np.linalg.norm(b - c, axis=-1)
    lat = np.clip(np.linalg.norm(t - a, axis=-1), eps, lab + lcb - eps)
    ac_ab_0 = angle(c - a, b - a)
    ba_bc_0 = angle(a - b, c - b)
    ac_at_0 = angle(c - a, t - a)
    ac_ab_1 = np.arccos(np.clip((lcb ** 2 - lab ** 2 - lat ** 2) / (-2 * lab * lat), -1.0, 1.0))
    ba_bc_1 = np.arccos(np.clip((lat ** 2 - lab ** 2 - lcb ** 2) / (-2 * lab * lcb), -1.0, 1.0))
    axis0 = quat.cross(c - a, b - a)
    if hinge is not None:  # straight limb: the bend plane is undefined, use the joint's hinge
        w = np.clip(np.linalg.norm(axis0, axis=-1, keepdims=True) / (1e-2 * lab[:, None] * lcb[:, None]), 0, 1)
        axis0 = w * n(axis0) + (1 - w) * n(hinge)
    axis0 = n(axis0)
    axis1 = quat.cross(c - a, t - a)
    # already on target: any axis works, the angle is zero
    axis1 = np.where(np.linalg.norm(axis1, axis=-1, keepdims=True) < 1e-9, axis0, n(axis1))
    r0 = quat.from_axis_angle(quat.rotate(quat.inv(a_gr), axis0), ac_ab_1 - ac_ab_0)
    r1 = quat.from_axis_angle(quat.rotate(quat.inv(b_gr), axis0), ba_bc_1 - ba_bc_0)
    r2 = quat.from_axis_angle(quat.rotate(quat.inv(a_gr), axis1), ac_at_0)
    return quat.normalize(quat.mul(a_lr, quat.mul(r2, r0))), quat.normalize(quat.mul(b_lr, r1))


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


def _pinned_goal(ankle, segments, plant=None):
    """Path (T, 3) of the pinned point (ball of the foot, or ankle) -> (goal (T, 3), weight (T,)):
    where it should be, and how pinned it is (the largest of the segments' ramps). On its pin (its
    mean position over the contact) during a contact,
    and eased between its own path and the pins around it: where the ease-out of one contact meets
    the ease-in of the next, both pull by their weights (normalised when they sum over 1), so the
    goal never jumps from one pin to the other in a frame. plant (T,): the point's height with the
    foot's lowest point on the floor (in its pose of that frame); a pin over the highest of those in
    its contact comes down to it, so a planted foot touches the floor instead of hovering."""
    T = len(ankle)
    pull = np.zeros_like(ankle)
    wsum = np.zeros(T)
    weight = np.zeros(T)
    inside = np.zeros(T, bool)
    goal = ankle.copy()
    for (s, e), w in zip(segments, _ramps(T, segments)):
        p = ankle[s:e].mean(axis=0)
        if plant is not None:
            p[1] = min(p[1], plant[s:e].max())
        pull += w[:, None] * (p - ankle)
        wsum += w
        np.maximum(weight, w, out=weight)
        goal[s:e] = p
        inside[s:e] = True
    eased = ankle + pull / np.maximum(wsum, 1.0)[:, None]
    return np.where(inside[:, None], goal, eased), weight


def lock_feet(skel, local_rot, root_pos, contacts, floor=0.0, legs=None, hinges=None, clearance=SWING_CLEARANCE):
    """Pin feet during contacts; returns a new local_rot (root path unchanged).

    legs: [(hip, knee, ankle, toe or None)] per contact column (default: the dance skeleton's);
    hinges: per leg (T, 3) world knee bend axes for straight legs (default: the dance skeleton's
    knee axis, -X of the knee frame); clearance: toe height kept over the floor while a foot is not
    in contact (0: toes only kept above the floor). Works on any Skeleton (a retarget target in
    rest-relative form too).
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
        if toe is None:
            goal, weight = _pinned_goal(pos[:, ankle], segs, np.full(T, ankle_min))
        else:
            lowest = np.minimum(_toe_low(skel, pos, grot, toe)[0], pos[:, ankle, 1])
            ball, weight = _pinned_goal(pos[:, toe], segs, floor + pos[:, toe, 1] - lowest)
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
            for _ in range(LIFT_PASSES):    # lifting the lower of toe and tip can leave the other under
                lifted = _lift_toes(skel, rot, pos, grot, ankle, toe, lift_floor)
                if lifted is rot:
                    break
                rot = lifted
                fk_update(skel, rot, pos, grot, hip)
    return quat.continuity(rot, axis=0)


def _reach(skel, rot, pos, grot, leg, goal, need, hinge=None):
    """Two-bone IK of leg (hip, knee, ankle) onto goal where `need`, the foot keeping its world
    orientation (so the toes stay where they were); rot, pos, grot updated in place."""
    hip, knee, ankle = leg
    T = rot.shape[0]
    ankle_world = grot[:, ankle].copy()
    if hinge is None:   # the dance skeleton's knees bend about -X of the knee frame
        hinge = quat.rotate(grot[:, knee], np.broadcast_to([-1.0, 0.0, 0.0], (T, 3)))
    a_lr, b_lr = two_bone_ik(pos[:, hip], pos[:, knee], pos[:, ankle], goal,
                             grot[:, hip], grot[:, knee], rot[:, hip], rot[:, knee], hinge)
    rot[need, hip] = a_lr[need]
    rot[need, knee] = b_lr[need]
    fk_update(skel, rot, pos, grot, hip)
    rot[need, ankle] = quat.mul(quat.inv(grot[need, skel.parents[ankle]]), ankle_world[need])
    fk_update(skel, rot, pos, grot, hip)


def _toe_low(skel, pos, grot, toe):
    """-> (height (T,) of the lower of the toe joint and its tip, tip (T, 3) or 0.0 without one)."""
    name = skel.names[toe]
    tip = pos[:, toe] + (quat.rotate(grot[:, toe], np.broadcast_to(skel.tips[name], pos[:, toe].shape))
                         if name in skel.tips else 0.0)
    return np.minimum(pos[:, toe, 1], tip[:, 1] if np.ndim(tip) else pos[:, toe, 1]), tip


def _lift_toes(skel, rot, pos, grot, ankle, toe, floor):
    """Pitch the foot up where its toe (joint or tip) would go below the floor (a height, or one per
    frame); pos/grot the world pose of rot."""
    low, tip = _toe_low(skel, pos, grot, toe)
    floor = np.broadcast_to(np.asarray(floor, np.float64), low.shape)
    bad = low < floor - 1e-4
    if not np.any(bad):
        return rot
    far = np.where((tip[:, 1] < pos[:, toe, 1])[:, None], tip, pos[:, toe]) if np.ndim(tip) else pos[:, toe]
    v = far[bad] - pos[bad, ankle]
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
