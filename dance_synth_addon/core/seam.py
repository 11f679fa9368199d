"""The hand-off from seed frames to generated ones, without a pop (inertialization).

Given history up to frame a-1, the model's first generated frames jump: measured on the bundled
weights at temperature 0 (its mean, no sampling noise), a joint turns by up to 80 degrees between
the last seed frame and the first generated one, 3-11x the take's 99th-percentile joint speed.
The generated motion is smooth from there on, so the jump is an offset, not jitter. Inertialize
removes it: at the seam the offset between where the seed was heading (its last frame moved on by
its own velocity) and the generated frame, and the difference of their velocities, decay as a
critically damped spring, (x0 + (v0 + y x0) t) exp(-y t), so position and velocity are continuous
at the seam and the generated motion is untouched after a few half-lives.
"""
import numpy as np

from . import quat

HALFLIFE_S = 0.2          # the offset's half-life: gone to 1 % in about 1.3 s
SEAM_S = 1.5              # a take's first this many seconds, where it hands off from its seed clip,
SEAM_BOUND = 1.5          # moving a joint faster than this many times the take's p99 is a pop


def joint_speeds(pos, fps):
    """(T - 1, J) speed of each joint between frames (m/s), pos (T, J, 3) joint positions."""
    return np.linalg.norm(np.diff(pos, axis=0), axis=-1) * fps


def seam_ratio(pos, fps, first_s=SEAM_S):
    """The fastest joint speed in a take's first first_s seconds (where a take seeded with a clip
    hands off from it) over the 99th percentile of the fastest joint's speed after them (above
    SEAM_BOUND: a pop). pos (T, J, 3) joint positions, T over first_s * fps."""
    v = joint_speeds(pos, fps).max(1)
    k = int(first_s * fps)
    return float(v[:k].max() / max(np.percentile(v[k:], 99), 1e-9))


def _decay(n, fps, halflife_s):
    """(n,) times in seconds from the seam, and the spring's rate y = 2 ln 2 / half-life (1/s)."""
    return np.arange(n) / fps, 2.0 * np.log(2.0) / max(halflife_s, 1e-3)


def inertialize(local_rot, root_pos, at, fps, halflife_s=HALFLIFE_S):
    """local_rot (T, J, 4), root_pos (T, 3): the motion with its jump between frames at-1 and at
    blended out over the frames from `at` on (new arrays; frames before `at` unchanged).
    Needs at >= 2 and at <= T - 2; otherwise the motion comes back as it was."""
    T = local_rot.shape[0]
    rot = quat.continuity(local_rot, axis=0)
    root = np.array(root_pos, dtype=np.float64, copy=True)
    if at < 2 or at > T - 2:
        return rot, root
    t, y = _decay(T - at, fps, halflife_s)
    # rotations: where the seed was heading at frame `at`, and its angular velocity (rad/s)
    w_src = quat.log(quat.mul(rot[at - 1], quat.inv(rot[at - 2]))) * fps           # (J, 3)
    w_dst = quat.log(quat.mul(rot[at + 1], quat.inv(rot[at]))) * fps
    q_src = quat.mul(quat.exp(w_src / fps), rot[at - 1])
    x0 = quat.log(quat.mul(q_src, quat.inv(rot[at])))                               # (J, 3) offset
    off = (x0[None] + (w_src - w_dst + y * x0)[None] * t[:, None, None]) * np.exp(-y * t)[:, None, None]
    rot[at:] = quat.mul(quat.exp(off), rot[at:])
    # root position: the same with positions and velocities
    v_src = (root[at - 1] - root[at - 2]) * fps
    v_dst = (root[at + 1] - root[at]) * fps
    p0 = root[at - 1] + v_src / fps - root[at]
    root[at:] += (p0[None] + (v_src - v_dst + y * p0)[None] * t[:, None]) * np.exp(-y * t)[:, None]
    return quat.normalize(rot), root


def splice(old_rot, old_root, old_contacts, new_rot, new_root, new_contacts, seed_frames):
    """A take continued: old (T0, J, 4) / (T0, 3) / (T0, 2) ending in the seed frames the
    continuation new (T1, ...) started from (its first seed_frames are those frames, re-encoded).
    The continuation is turned and moved so its first frame has the heading and floor position of
    old's first seed frame, then replaces old from there. -> (rot, root, contacts) of the whole take."""
    S = seed_frames
    turn = quat.from_yaw(np.array(quat.yaw(old_rot[-S, 0]) - quat.yaw(new_rot[0, 0])))
    rot = np.array(new_rot, copy=True)
    rot[:, 0] = quat.mul(turn[None], new_rot[:, 0])
    flat = np.array([1.0, 0.0, 1.0])
    root = quat.rotate(turn[None], new_root - new_root[0] * flat) + old_root[-S] * flat
    full_rot = quat.continuity(np.concatenate([old_rot[:-S], rot]), axis=0)
    return full_rot, np.concatenate([old_root[:-S], root]), np.concatenate([old_contacts[:-S], new_contacts])
