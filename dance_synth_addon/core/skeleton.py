"""The dance skeleton as arrays (names, parents, rest offsets), forward kinematics, and the
solver that turns joint positions (mocap landmarks) into joint rotations.

Core's frame: Y is up, the rest pose faces +Z, the character's left is +X, units are metres.
The conversion to Blender's Z-up happens only in bake.py.
Rotations are local (relative to the parent), as (..., J, 4) quaternions (w, x, y, z).
"""
import numpy as np

from . import quat

JOINT_NAMES = (
    "Hips", "Spine", "Chest", "Neck", "Head",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand",
    "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToe",
    "RightUpLeg", "RightLeg", "RightFoot", "RightToe",
)
PARENTS = (-1, 0, 1, 2, 3, 2, 5, 6, 7, 2, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19)
# End sites (tips of leaf bones), as offsets in the leaf's rest frame direction.
LEAVES = ("Head", "LeftHand", "RightHand", "LeftToe", "RightToe")
# Joints whose speeds make the dance melody line (paper: shoulders, elbows, hands, knees, feet, head).
MELODY_JOINTS = ("LeftArm", "RightArm", "LeftForeArm", "RightForeArm", "LeftHand", "RightHand",
                 "LeftLeg", "RightLeg", "LeftFoot", "RightFoot", "Head")
FEET = ("LeftFoot", "RightFoot")
TOES = ("LeftToe", "RightToe")

_UP = np.array([0.0, 1.0, 0.0])
_X = np.array([1.0, 0.0, 0.0])
_Z = np.array([0.0, 0.0, 1.0])

# Rest directions of each bone (joint offset from its parent) and the default bone lengths (m),
# the mean body of the training data (training/data.py measures it and stores it in the weights).
_REST_DIRS = {
    "Spine": _UP, "Chest": _UP, "Neck": _UP, "Head": _UP,
    "LeftShoulder": _UP, "RightShoulder": _UP,  # clavicles start at the neck base
    "LeftArm": _X, "LeftForeArm": _X, "LeftHand": _X,
    "RightArm": -_X, "RightForeArm": -_X, "RightHand": -_X,
    "LeftUpLeg": np.array([1.0, -0.25, 0.0]), "RightUpLeg": np.array([-1.0, -0.25, 0.0]),
    "LeftLeg": -_UP, "LeftFoot": -_UP, "RightLeg": -_UP, "RightFoot": -_UP,
    "LeftToe": np.array([0.0, -0.5, 1.0]), "RightToe": np.array([0.0, -0.5, 1.0]),
}
_TIP_DIRS = {"Head": _UP, "LeftHand": _X, "RightHand": -_X, "LeftToe": _Z, "RightToe": _Z}
DEFAULT_LENGTHS = {
    "Spine": 0.12, "Chest": 0.14, "Neck": 0.20, "Head": 0.10,
    "LeftShoulder": 0.20, "RightShoulder": 0.20,
    "LeftArm": 0.17, "LeftForeArm": 0.28, "LeftHand": 0.26,
    "RightArm": 0.17, "RightForeArm": 0.28, "RightHand": 0.26,
    "LeftUpLeg": 0.10, "RightUpLeg": 0.10,
    "LeftLeg": 0.44, "LeftFoot": 0.42, "RightLeg": 0.44, "RightFoot": 0.42,
    "LeftToe": 0.13, "RightToe": 0.13,
}
DEFAULT_TIP_LENGTHS = {"Head": 0.15, "LeftHand": 0.08, "RightHand": 0.08, "LeftToe": 0.05, "RightToe": 0.05}

# Secondary axis of each joint's frame in the rest pose (see solve_rotations).
_REST_HINTS = {
    "Hips": _X, "Spine": _X, "Chest": _X, "Neck": _X, "Head": _X,
    "LeftShoulder": _UP, "RightShoulder": _UP,
    "LeftArm": -_UP, "LeftForeArm": -_UP, "RightArm": _UP, "RightForeArm": _UP,  # elbow hinge axis
    "LeftHand": _Z, "RightHand": _Z,  # thumb side, palms down
    "LeftUpLeg": _X, "LeftLeg": _X, "LeftFoot": _X, "LeftToe": _X,  # knee hinge axis
    "RightUpLeg": _X, "RightLeg": _X, "RightFoot": _X, "RightToe": _X,
}
_CHILD = {  # the joint (or tip landmark) each joint's bone points at
    "Hips": "Spine", "Spine": "Chest", "Chest": "Neck", "Neck": "Head", "Head": "HeadTip",
    "LeftShoulder": "LeftArm", "LeftArm": "LeftForeArm", "LeftForeArm": "LeftHand", "LeftHand": "LeftHandTip",
    "RightShoulder": "RightArm", "RightArm": "RightForeArm", "RightForeArm": "RightHand", "RightHand": "RightHandTip",
    "LeftUpLeg": "LeftLeg", "LeftLeg": "LeftFoot", "LeftFoot": "LeftToe", "LeftToe": "LeftToeTip",
    "RightUpLeg": "RightLeg", "RightLeg": "RightFoot", "RightFoot": "RightToe", "RightToe": "RightToeTip",
}
# Landmarks solve_rotations needs: every joint plus these.
EXTRA_LANDMARKS = ("HeadTip", "LeftHandTip", "RightHandTip", "LeftHandSide", "RightHandSide",
                   "LeftToeTip", "RightToeTip")
MIRROR = {n: (n.replace("Left", "Right") if n.startswith("Left") else n.replace("Right", "Left"))
          for n in JOINT_NAMES}


class Skeleton:
    """Names, parents and rest offsets (J, 3) in metres; offsets[0] is zero (root)."""

    def __init__(self, names, parents, offsets, tips):
        self.names = tuple(names)
        self.parents = np.asarray(parents, dtype=np.int64)
        self.offsets = np.asarray(offsets, dtype=np.float64).reshape(len(self.names), 3)
        self.tips = {k: np.asarray(v, dtype=np.float64) for k, v in tips.items()}
        self.index = {n: i for i, n in enumerate(self.names)}
        for j, p in enumerate(self.parents):
            if j > 0 and not 0 <= p < j:
                raise ValueError("parents must come before their children")

    @classmethod
    def from_lengths(cls, lengths=None, tip_lengths=None):
        lengths = dict(DEFAULT_LENGTHS, **(lengths or {}))
        tip_lengths = dict(DEFAULT_TIP_LENGTHS, **(tip_lengths or {}))
        offsets = np.zeros((len(JOINT_NAMES), 3))
        for j, name in enumerate(JOINT_NAMES[1:], start=1):
            d = _REST_DIRS[name]
            offsets[j] = d / np.linalg.norm(d) * lengths[name]
        tips = {n: _TIP_DIRS[n] * tip_lengths[n] for n in LEAVES}
        return cls(JOINT_NAMES, PARENTS, offsets, tips)

    @classmethod
    def default(cls):
        return cls.from_lengths()

    def to_dict(self):
        return {"names": list(self.names), "parents": self.parents.tolist(),
                "offsets": self.offsets.tolist(), "tips": {k: v.tolist() for k, v in self.tips.items()}}

    @classmethod
    def from_dict(cls, d):
        return cls(d["names"], d["parents"], d["offsets"], d["tips"])

    def idx(self, names):
        return [self.index[n] for n in names]

    @property
    def mirror_index(self):
        return np.array([self.index[MIRROR[n]] for n in self.names])

    def leg_length(self):
        """Hip joint to ankle, metres: scales root motion between bodies."""
        i = self.index
        return float(np.linalg.norm(self.offsets[i["LeftLeg"]]) + np.linalg.norm(self.offsets[i["LeftFoot"]]))

    def rest_positions(self):
        return fk(self, quat.identity((len(self.names),)), np.zeros(3))[0]

    def rest_hips_height(self):
        """Height of the root above the rest pose's lowest point (joints and end sites), metres."""
        rest = self.rest_positions()
        low = min(rest[:, 1].min(), min(rest[self.index[n], 1] + t[1] for n, t in self.tips.items()))
        return -float(low)


def fk(skel, local_rot, root_pos):
    """Forward kinematics.

    local_rot (..., J, 4) local quaternions, root_pos (..., 3) metres.
    Returns (world positions (..., J, 3), world rotations (..., J, 4)).
    """
    local_rot = np.asarray(local_rot, np.float64)
    lead = np.broadcast_shapes(local_rot.shape[:-2], np.shape(root_pos)[:-1])
    gr = np.empty(lead + (len(skel.names), 4))
    gp = np.empty(lead + (len(skel.names), 3))
    gr[..., 0, :] = local_rot[..., 0, :]
    gp[..., 0, :] = root_pos
    for c, p in _levels(skel):          # a depth of the tree at a time: the same numbers, fewer calls
        gr[..., c, :] = quat.mul(gr[..., p, :], local_rot[..., c, :])
        gp[..., c, :] = gp[..., p, :] + quat.rotate(gr[..., p, :], np.broadcast_to(skel.offsets[c], gp[..., p, :].shape))
    return gp, gr


def _levels(skel):
    """[(joints, their parents)] for each depth of the tree below the root, root side first."""
    if getattr(skel, "_levels", None) is None:
        depth = np.zeros(len(skel.names), np.int64)
        for j in range(1, len(skel.names)):
            depth[j] = depth[skel.parents[j]] + 1
        skel._levels = [(np.nonzero(depth == d)[0], skel.parents[depth == d]) for d in range(1, int(depth.max()) + 1)]
    return skel._levels


def fk_update(skel, local_rot, world_pos, world_rot, top):
    """fk() in place for joint `top` and its descendants, after their local rotations changed (the
    rest of the skeleton as it was): the same numbers as a full fk(), at the cost of the subtree."""
    inside = np.zeros(len(skel.names), bool)
    inside[top] = True
    for j in range(top, len(skel.names)):   # parents come before their children (as in fk)
        p = skel.parents[j]
        if j != top and not (p >= 0 and inside[p]):
            continue
        inside[j] = True
        if p < 0:
            world_rot[..., j, :] = local_rot[..., j, :]
            continue
        world_rot[..., j, :] = quat.mul(world_rot[..., p, :], local_rot[..., j, :])
        world_pos[..., j, :] = world_pos[..., p, :] + quat.rotate(
            world_rot[..., p, :], np.broadcast_to(skel.offsets[j], world_pos[..., p, :].shape))


def tip_positions(skel, world_pos, world_rot):
    """End-site positions of the leaf bones: dict name -> (..., 3)."""
    out = {}
    for n, off in skel.tips.items():
        j = skel.index[n]
        out[n] = world_pos[..., j, :] + quat.rotate(world_rot[..., j, :], np.broadcast_to(off, world_pos[..., j, :].shape))
    return out


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def _frame(primary, hint):
    """Orthonormal frame (..., 3, 3) with columns [primary, hint orthogonalised, primary x hint]."""
    a = _unit(primary)
    b = hint - np.sum(hint * a, axis=-1, keepdims=True) * a
    b = _unit(b)
    c = quat.cross(a, b)
    return np.stack([a, b, c], axis=-1)


def _hinge_normal(upper, lower, fallback):
    """Bend-plane normal of a hinge (elbow, knee), falling back to `fallback` when the limb is straight."""
    n = quat.cross(_unit(upper), _unit(lower))
    s = np.linalg.norm(n, axis=-1, keepdims=True)
    w = np.clip((s - 0.05) / 0.20, 0.0, 1.0)  # straight (<3 deg) -> fallback, bent (>14 deg) -> own normal
    return _unit(w * _unit(n) + (1.0 - w) * fallback)


def solve_rotations(skel, lm):
    """Joint positions -> local rotations of the dance skeleton.

    lm: dict of landmark name -> (T, 3) world positions (metres, Y-up), one per joint of the
    skeleton plus EXTRA_LANDMARKS. Each joint gets a frame from its bone direction (towards its
    child) and a secondary axis (body lateral, hinge normal of elbow/knee, thumb side of the hand);
    the same construction on the rest pose gives the rest frame; world rotation = frame * rest^T.
    Returns (local_rot (T, J, 4), root_pos (T, 3)) with root_pos = lm["Hips"].
    Bone lengths come from `skel`, so FK reproduces the landmarks' directions, not their lengths.
    """
    T = lm["Hips"].shape[0]
    J = len(skel.names)
    rest = skel.rest_positions()
    rest_lm = {n: rest[j] for j, n in enumerate(skel.names)}
    for n, off in skel.tips.items():
        rest_lm[n + "Tip"] = rest_lm[n] + off
    lat_hips = _unit(lm["LeftUpLeg"] - lm["RightUpLeg"])
    lat_sh = _unit(lm["LeftArm"] - lm["RightArm"])
    G = np.zeros((T, J, 3, 3))
    rest_F = {}

    def hint_for(name, F_parent):
        if name in ("Hips",):
            return lat_hips
        if name == "Spine":
            return _unit(lat_hips + lat_sh)
        if name in ("Chest", "Neck", "Head"):
            return lat_sh
        if name.endswith("Shoulder"):
            return lm["Neck"] - lm["Chest"]
        if name.endswith("Hand"):
            return lm[name + "Side"] - lm[name]
        side = "Left" if name.startswith("Left") else "Right"
        if name.endswith(("Arm", "ForeArm")):
            upper = lm[side + "ForeArm"] - lm[side + "Arm"]
            lower = lm[side + "Hand"] - lm[side + "ForeArm"]
            fb_parent = G[:, skel.index[side + "Shoulder"]]
            rest_upper = rest_lm[side + "ForeArm"] - rest_lm[side + "Arm"]
        else:  # legs and feet hinge on the knee
            upper = lm[side + "Leg"] - lm[side + "UpLeg"]
            lower = lm[side + "Foot"] - lm[side + "Leg"]
            fb_parent = G[:, 0]
            rest_upper = rest_lm[side + "Leg"] - rest_lm[side + "UpLeg"]
        # Fallback: the rest hinge axis swung along with the upper bone (in its parent's frame).
        up_local = np.einsum("tji,tj->ti", fb_parent, upper)
        swing = quat.between(np.broadcast_to(rest_upper, up_local.shape), up_local)
        fb = np.einsum("tij,tj->ti", fb_parent, quat.rotate(swing, np.broadcast_to(_REST_HINTS[name], up_local.shape)))
        return _hinge_normal(upper, lower, fb)

    for j, name in enumerate(skel.names):
        child = _CHILD[name]
        primary = lm[child] - lm[name]
        hint = hint_for(name, None)
        F = _frame(primary, hint)
        rF = _frame(rest_lm[child] - rest_lm[name], _REST_HINTS[name])
        rest_F[name] = rF
        G[:, j] = F @ rF.T
    local = np.zeros((T, J, 3, 3))
    for j in range(J):
        p = skel.parents[j]
        local[:, j] = G[:, j] if p < 0 else np.swapaxes(G[:, p], -1, -2) @ G[:, j]
    q = quat.continuity(quat.from_matrix(local), axis=0)
    return q, np.array(lm["Hips"], dtype=np.float64)


def landmarks_from_fk(skel, local_rot, root_pos):
    """The landmark dict solve_rotations expects, from a motion on `skel` (inverse check)."""
    pos, rot = fk(skel, local_rot, root_pos)
    lm = {n: pos[..., j, :] for j, n in enumerate(skel.names)}
    tips = tip_positions(skel, pos, rot)
    for n, p in tips.items():
        lm[n + "Tip"] = p
    for side in ("Left", "Right"):
        j = skel.index[side + "Hand"]
        lm[side + "HandSide"] = pos[..., j, :] + quat.rotate(rot[..., j, :], np.broadcast_to(0.05 * _Z, pos[..., j, :].shape))
    return lm
