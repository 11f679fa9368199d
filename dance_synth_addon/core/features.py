"""Motion <-> feature frames: the one implementation of the model's frame layout.

A feature frame (paper, section 3), for J joints:
  root   4      delta heading about +Y (rad/frame), delta x and delta z of the root in the previous
                frame's heading frame (m/frame), root height (m)
  rot    3J     exp-map local rotations; the root's with its heading removed
  angvel 3J     exp-map of the local rotation change, times fps (rad/s)
  pos    3J     joint positions in the root's heading frame, relative to the root's ground point (m)
  vel    3J     joint velocities in the heading frame (m/s)
  contact 2     left/right foot contact (0/1)
`layout(J)` gives the slices; it is written into the weights metadata so no other module
hard-codes an index. Decoding uses root + rot (+ contact); pos/vel are for the model to learn from.
"""
import numpy as np

from . import quat
from .skeleton import fk, TOES, FEET, MELODY_JOINTS

CONTACT_HEIGHT = 0.05   # m above the joint's rest height over the floor
CONTACT_SPEED = 0.45    # m/s


def layout(n_joints):
    J3 = 3 * n_joints
    parts = [("root", 4), ("rot", J3), ("angvel", J3), ("pos", J3), ("vel", J3), ("contact", 2)]
    out, start = {}, 0
    for name, size in parts:
        out[name] = [start, start + size]
        start += size
    out["size"] = start
    return out


def melody_speed_index(skel):
    """(M, 3) feature indices of the velocity of each melody-line joint (skeleton.MELODY_JOINTS):
    the norm of each row, summed, is the frame's unsmoothed dance melody value (m/s)."""
    v0 = layout(len(skel.names))["vel"][0]
    return np.array([[v0 + 3 * j + i for i in range(3)] for j in skel.idx(MELODY_JOINTS)])


def _sl(lay, name):
    a, b = lay[name]
    return slice(a, b)


def heading_of(root_rot):
    return quat.yaw(root_rot)


def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def foot_contacts(skel, world_pos, fps):
    """(T, J, 3) world positions (floor at y=0) -> (T, 2) contact labels from foot/toe height and speed."""
    rest = skel.rest_positions()
    floor_rest = min(rest[:, 1].min(), min(rest[skel.index[n], 1] + skel.tips[n][1] for n in TOES))
    out = []
    for foot, toe in zip(FEET, TOES):
        c = np.zeros(world_pos.shape[0], dtype=bool)
        for name in (foot, toe):
            j = skel.index[name]
            h0 = rest[j, 1] - floor_rest
            y = world_pos[:, j, 1]
            v = np.zeros(world_pos.shape[0])
            v[1:] = np.linalg.norm(np.diff(world_pos[:, j], axis=0), axis=-1) * fps
            v[0] = v[1] if len(v) > 1 else 0.0
            c |= (y < h0 + CONTACT_HEIGHT) & (v < CONTACT_SPEED)
        out.append(c)
    return np.stack(out, axis=-1).astype(np.float64)


def encode(skel, local_rot, root_pos, fps, contacts=None):
    """Motion -> features (T, D). local_rot (T, J, 4), root_pos (T, 3) metres, floor at y = 0."""
    T, J = local_rot.shape[:2]
    lay = layout(J)
    pos, _ = fk(skel, local_rot, root_pos)
    if contacts is None:
        contacts = foot_contacts(skel, pos, fps)
    h = heading_of(local_rot[:, 0])
    inv_h = quat.from_yaw(-h)                                  # (T, 4)
    rot = np.array(local_rot, copy=True)
    rot[:, 0] = quat.mul(inv_h, local_rot[:, 0])
    rot = quat.continuity(rot, axis=0)
    x = np.zeros((T, lay["size"]))
    d = np.zeros((T, 4))
    d[1:, 0] = _wrap(np.diff(h))
    step = np.zeros((T, 3))
    step[1:] = root_pos[1:] - root_pos[:-1]
    step[1:] = quat.rotate(inv_h[:-1], step[1:])
    d[:, 1] = step[:, 0]
    d[:, 2] = step[:, 2]
    d[:, 3] = root_pos[:, 1]
    x[:, _sl(lay, "root")] = d
    x[:, _sl(lay, "rot")] = quat.log(rot).reshape(T, -1)
    av = np.zeros((T, J, 3))
    av[1:] = quat.log(quat.mul(quat.inv(rot[:-1]), rot[1:])) * fps
    x[:, _sl(lay, "angvel")] = av.reshape(T, -1)
    ground = root_pos * np.array([1.0, 0.0, 1.0])
    rel = quat.rotate(inv_h[:, None], pos - ground[:, None])
    x[:, _sl(lay, "pos")] = rel.reshape(T, -1)
    vel = np.zeros((T, J, 3))
    vel[1:] = (pos[1:] - pos[:-1]) * fps
    vel = quat.rotate(inv_h[:, None], vel)
    x[:, _sl(lay, "vel")] = vel.reshape(T, -1)
    x[:, _sl(lay, "contact")] = contacts
    return x


def rederive(skel, prev, cur, fps):
    """Frame `cur` (..., D) unnormalised, after `prev`, with its angvel, pos and vel features made
    those its own rotations and root imply (what encode gives for these two frames), the rest kept.
    A sampled frame's redundant features are drawn apart from its rotations; synthesis can hand the
    network these instead (Settings.reread). prev's pos features are taken as its positions."""
    J = len(skel.names)
    lay = layout(J)
    lead = cur.shape[:-1]
    out = np.array(cur, dtype=np.float64, copy=True)
    q0 = quat.exp(np.asarray(prev, np.float64)[..., _sl(lay, "rot")].reshape(lead + (J, 3)))
    q1 = quat.exp(out[..., _sl(lay, "rot")].reshape(lead + (J, 3)))
    out[..., _sl(lay, "angvel")] = (quat.log(quat.mul(quat.inv(q0), q1)) * fps).reshape(lead + (3 * J,))
    d = out[..., _sl(lay, "root")]
    root = np.zeros(lead + (3,))
    root[..., 1] = d[..., 3]
    here = _positions(skel, q1, root)                     # in its own heading frame, over its ground point
    out[..., _sl(lay, "pos")] = here.reshape(lead + (3 * J,))
    step = np.zeros(lead + (3,))
    step[..., 0], step[..., 2] = d[..., 1], d[..., 2]      # the root's move, in prev's heading frame
    before = np.asarray(prev, np.float64)[..., _sl(lay, "pos")].reshape(lead + (J, 3)) - step[..., None, :]
    turn = quat.from_yaw(-d[..., 0])                       # prev's heading frame seen from this one
    out[..., _sl(lay, "vel")] = ((here - quat.rotate(turn[..., None, :], before)) * fps).reshape(lead + (3 * J,))
    return out


def _positions(skel, q, root):
    """fk()'s joint positions (..., J, 3) through rotation matrices: rederive runs once per sampled
    frame, where fk's quaternion products cost 0.4 ms a frame; this a tenth (equal to 1e-12,
    tests/test_synth.py)."""
    from .skeleton import _levels
    R = quat.to_matrix(q)                                 # (..., J, 3, 3) local
    W = np.empty_like(R)
    P = np.empty(q.shape[:-1] + (3,))
    W[..., 0, :, :] = R[..., 0, :, :]
    P[..., 0, :] = root
    for c, p in _levels(skel):
        W[..., c, :, :] = W[..., p, :, :] @ R[..., c, :, :]
        P[..., c, :] = P[..., p, :] + (W[..., p, :, :] @ skel.offsets[c][..., None])[..., 0]
    return P


def decode(skel, x, start_heading=0.0, start_xz=(0.0, 0.0)):
    """Features (T, D) -> (local_rot (T, J, 4), root_pos (T, 3), contacts (T, 2)).

    The root path is integrated from the per-frame deltas, starting at start_heading (rad)
    and start_xz (m) at frame 0.
    """
    J = len(skel.names)
    lay = layout(J)
    T = x.shape[0]
    d = x[:, _sl(lay, "root")]
    h = start_heading + np.cumsum(np.concatenate([[0.0], d[1:, 0]]))
    rot = quat.exp(x[:, _sl(lay, "rot")].reshape(T, J, 3))
    rot[:, 0] = quat.mul(quat.from_yaw(h), rot[:, 0])
    step = np.zeros((T, 3))
    step[:, 0] = d[:, 1]
    step[:, 2] = d[:, 2]
    step[1:] = quat.rotate(quat.from_yaw(h[:-1]), step[1:])
    step[0] = 0.0
    root = np.cumsum(step, axis=0) + np.array([start_xz[0], 0.0, start_xz[1]])
    root[:, 1] = d[:, 3]
    contacts = x[:, _sl(lay, "contact")]
    return quat.continuity(rot, axis=0), root, contacts


def mirror_motion(skel, local_rot, root_pos):
    """Left/right mirror across the YZ plane (x -> -x): swaps sides, negates x of positions.

    A rotation mirrored in the x=0 plane keeps w, x and negates y, z.
    """
    mi = skel.mirror_index
    q = local_rot[:, mi] * np.array([1.0, 1.0, -1.0, -1.0])
    p = root_pos * np.array([-1.0, 1.0, 1.0])
    return q, p
