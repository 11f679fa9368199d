"""Rest-pose aware retargeting math (no bpy): a Motion on the dance skeleton -> bone-space
rotations and root translation for any target rig, described by its rest pose.

The rig comes in world space (the armature object's transform and parents applied, so FBX's 90
degree rotation and 0.01 scale, glTF's parent empties are part of it), in core's axes (Y up).
rig_frame() reads its own up and facing from its rest pose (feet to head, left to right hip), the
rig is turned into that frame, where it stands Y up facing +Z as the dance skeleton does, and
everything below runs there. For each mapped target bone b (dance joint j):
  Q_b  = shortest rotation taking j's rest bone direction to b's rest bone direction
  W_b  = G_j(t) * Q_b^-1            (b's world rotation relative to its rest)
  basis_b = B_b^-1 * (W_parent^-1 W_b) * B_b   (B_b: b's rest orientation)
so each target bone points where its dance bone points, whatever the rig's rest pose (T or A).
Unmapped bones (Spine1..3 between mapped Spine and Chest, say) keep their rest pose relative to
their parent: the dance's bend lands on the mapped bones, and the new action keys the unmapped
ones at rest so whatever pose the file had does not remain. Root translation is scaled by the
ratio of leg lengths; the hips path comes back in world space.
"""
from dataclasses import dataclass

import numpy as np

from . import footlock, quat
from .skeleton import Skeleton, fk


@dataclass
class TargetRig:
    """names (N,), parents (N,) (-1 for roots), rest heads (N, 3) and tails (N, 3), rest
    orientations (N, 3, 3): all in the armature's space, converted to core's frame (Y up)."""
    names: list
    parents: np.ndarray
    heads: np.ndarray
    tails: np.ndarray
    rest: np.ndarray

    def index(self, name):
        return self.names.index(name)

    def subset(self, keep):
        """The bones in `keep` and their ancestors only (parents first, as before): the retarget
        needs no other bone, and a production rig has hundreds (Rigify: 706)."""
        need = set()
        for n in keep:
            i = self.index(n)
            while i >= 0 and i not in need:
                need.add(i)
                i = int(self.parents[i])
        idx = sorted(need)
        new = {o: k for k, o in enumerate(idx)}
        parents = np.array([new[int(self.parents[o])] if self.parents[o] >= 0 else -1 for o in idx])
        return TargetRig([self.names[o] for o in idx], parents, self.heads[idx], self.tails[idx], self.rest[idx])

    def rotated(self, q):
        """The same rig turned by quaternion q about the origin."""
        R = quat.to_matrix(q)
        return TargetRig(list(self.names), self.parents.copy(), self.heads @ R.T, self.tails @ R.T,
                         np.einsum("ij,njk->nik", R, self.rest))

    def rest_relative_skeleton(self):
        """The rig as a core Skeleton whose local rotations are rotations relative to the rest pose
        (offsets = rest head differences), so core's fk/IK apply to it unchanged."""
        if not all(p < i for i, p in enumerate(self.parents)):
            raise ValueError("target bones must be listed parents first")
        # extra roots (IK targets, props) hang off bone 0 so one root position places everything
        parents = [-1] + [p if p >= 0 else 0 for p in self.parents[1:]]
        off = np.array([self.heads[i] - self.heads[p] if i > 0 else np.zeros(3) for i, p in enumerate(parents)])
        tips = {n: self.tails[i] - self.heads[i] for i, n in enumerate(self.names)}
        return Skeleton(self.names, parents, off, tips)


def plausible_tails(heads, tails, parents):
    """Tails (N, 3) no farther from their heads than the bone's head is from its parent's head: glTF
    stores no tails and its importer guesses them (measured: toes 8.8 m long on a 0.01-scaled rig),
    and a leaf's tail is what the feet stand on."""
    heads, tails = np.asarray(heads, float), np.asarray(tails, float)
    out = tails.copy()
    for i, p in enumerate(parents):
        if p < 0:
            continue
        cap = np.linalg.norm(heads[i] - heads[p])
        d = tails[i] - heads[i]
        n = np.linalg.norm(d)
        if cap > 1e-9 and n > cap:
            out[i] = heads[i] + d * (cap / n)
    return out


def _mapped_child(skel, j, mapping):
    """The nearest descendant of dance joint j that is mapped (Hips prefers the spine)."""
    kids = [c for c in range(len(skel.names)) if skel.parents[c] == j]
    if skel.names[j] == "Hips":
        kids.sort(key=lambda c: skel.names[c] != "Spine")
    for c in kids:
        if skel.names[c] in mapping:
            return c
    for c in kids:
        d = _mapped_child(skel, c, mapping)
        if d is not None:
            return d
    return None


def alignments(skel, rig, mapping):
    """Per mapped dance joint: Q taking its rest bone direction to the target bone's (core frame)."""
    rest = skel.rest_positions()
    out = {}
    for jname, bname in mapping.items():
        j = skel.index[jname]
        b = rig.index(bname)
        c = _mapped_child(skel, j, mapping)
        if c is not None:
            d_src = rest[c] - rest[j]
            d_tgt = rig.heads[rig.index(mapping[skel.names[c]])] - rig.heads[b]
        else:  # a leaf of the map (hand, head, toe): the tip direction vs the bone's own axis
            d_src = skel.tips.get(jname, rest[j] - rest[skel.parents[j]])
            d_tgt = rig.tails[b] - rig.heads[b]
        if np.linalg.norm(d_src) < 1e-9 or np.linalg.norm(d_tgt) < 1e-9:
            out[jname] = quat.identity()
        else:
            out[jname] = quat.between(d_src, d_tgt)
    return out


def _unit(v):
    n = np.linalg.norm(v)
    return v / n if n > 1e-12 else v


def body_axes(up_from, up_to, left, right):
    """(up, forward) unit vectors of a body: up from `up_from` (feet) to `up_to` (head), forward
    perpendicular to it and to the left-to-right line (core's convention: a body facing +Z with
    Y up has its left side at +X)."""
    up = _unit(np.asarray(up_to, float) - np.asarray(up_from, float))
    lat = np.asarray(left, float) - np.asarray(right, float)
    lat = _unit(lat - up * (lat @ up))
    return up, np.cross(lat, up)


SNAP_DEG = 15.0   # a body axis this close to an axis of the world or the armature is that axis


def snap_axis(v, axes, max_deg=SNAP_DEG):
    """v (unit) replaced by the nearest of +-axes (rows, unit) if within max_deg, else v."""
    if len(axes) == 0:
        return v
    axes = np.concatenate([axes, -axes])
    cos = axes @ v
    k = int(np.argmax(cos))
    return axes[k].copy() if cos[k] >= np.cos(np.radians(max_deg)) else v


def rig_frame(rig, mapping, axes=None):
    """The rotation taking core's body frame (Y up, facing +Z) to the rig's rest frame, read off its
    rest pose: up from the midpoint of the feet to the head (or neck, chest), facing from the
    left-to-right line of the hips and shoulders. Each is snapped to the nearest of `axes` (rows,
    unit; default the world axes; give the armature's too) within SNAP_DEG: a body's head sits a
    degree or two ahead of its feet, and a dance that follows that lean travels on a tilted floor
    (1.4 degrees: 2 cm under the floor a metre from the start). -> (quaternion, up tilt from core's
    +Y in degrees, facing in degrees about up, 0 = +Z)."""
    def head(j):
        return rig.heads[rig.index(mapping[j])]
    top = next((head(j) for j in ("Head", "Neck", "Chest") if j in mapping), None)
    if top is None:
        top = (head("LeftHand") + head("RightHand")) / 2     # only limbs mapped: hands are still above the feet
    feet = (head("LeftFoot") + head("RightFoot")) / 2
    lat_l = head("LeftUpLeg") + (head("LeftArm") if "LeftArm" in mapping else head("LeftUpLeg"))
    lat_r = head("RightUpLeg") + (head("RightArm") if "RightArm" in mapping else head("RightUpLeg"))
    up, fwd = body_axes(feet, top, lat_l, lat_r)
    if np.linalg.norm(up) < 0.5 or np.linalg.norm(fwd) < 0.5:
        return quat.identity(), 0.0, 0.0
    axes = np.eye(3) if axes is None else np.asarray(axes, np.float64)
    up = snap_axis(up, axes)
    fwd = _unit(fwd - up * (fwd @ up))
    fwd = snap_axis(fwd, axes[np.abs(axes @ up) < 1e-6])    # only axes square to the up chosen
    # the rotation whose columns are the rig's left, up, forward: core's X, Y, Z go there
    R = np.column_stack([np.cross(up, fwd), up, fwd])
    q = quat.normalize(quat.from_matrix(R))
    tilt = float(np.degrees(np.arccos(np.clip(up[1], -1.0, 1.0))))
    facing = float(np.degrees(np.arctan2(fwd[0], fwd[2])))
    return q, tilt, facing


def rig_floor(rig, mapping):
    """Height of the rig's soles in its rest pose: the lowest foot/toe head or toe tail."""
    ys = []
    for side in ("Left", "Right"):
        for n in ("Foot", "Toe"):
            if side + n in mapping:
                i = rig.index(mapping[side + n])
                ys += [rig.heads[i][1]] + ([rig.tails[i][1]] if n == "Toe" else [])
    return float(min(ys))


def aligned_rest(rig, mapping, Q):
    """The rig posed as the dance skeleton's rest pose asks (every mapped bone turned by Q^-1,
    the bones between at rest relative to their parent), hips where they are: a TargetRig."""
    N = len(rig.names)
    by_bone = {rig.index(b): j for j, b in mapping.items()}
    W = np.zeros((N, 4))
    for i in range(N):
        W[i] = quat.inv(Q[by_bone[i]]) if i in by_bone else (W[rig.parents[i]] if rig.parents[i] >= 0 else quat.identity())
    rs = rig.rest_relative_skeleton()
    local = np.array([W[i] if p < 0 else quat.mul(quat.inv(W[p]), W[i]) for i, p in enumerate(rs.parents)])
    heads = fk(rs, local[None], rig.heads[0][None])[0][0]
    tails = heads + quat.rotate(W, rig.tails - rig.heads)
    return TargetRig(rig.names, rig.parents, heads, tails, rig.rest)


def leg_length(rig, mapping, side="Left"):
    h, k, a = (rig.heads[rig.index(mapping[side + n])] for n in ("UpLeg", "Leg", "Foot"))
    return float(np.linalg.norm(k - h) + np.linalg.norm(a - k))


@dataclass
class RetargetResult:
    basis: np.ndarray        # (T, N, 4) bone-space rotations of every target bone
    world: np.ndarray        # (T, N, 4) rotations relative to rest, in the rig's own frame
    hips_pos: np.ndarray     # (T, 3) target hips head position, world space (core axes)
    hips: int                # index of the target hips bone
    scale: float             # target leg length / dance leg length
    floor: float             # the target's floor height in its own frame (y)
    frame: np.ndarray = None  # (4,) rig_frame's rotation: the rig's own frame -> world
    tilt: float = 0.0        # the rig's up, degrees from world up
    facing: float = 0.0      # the rig's rest facing, degrees about up (0 = core +Z)


def retarget(skel, local_rot, root_pos, rig, mapping, contacts=None, clean_feet=False, axes=None, glide=False):
    """Dance motion -> RetargetResult for `rig` (world space, core axes). mapping: dance joint ->
    target bone name; axes: as rig_frame's; glide: clean_feet lets the target's feet glide in
    contact as the dance's do (scaled to the rig; for a take whose foot lock kept part of the
    model's glide, its style's pin strength under 1), instead of pinning them. The dance starts
    where the rig stands and faces where it faces."""
    A, tilt, facing = rig_frame(rig, mapping, axes)
    origin = rig.heads[rig.index(mapping["Hips"])].copy()
    own = TargetRig(rig.names, rig.parents, rig.heads - origin, rig.tails - origin, rig.rest).rotated(quat.inv(A))
    res = _retarget_upright(skel, local_rot, root_pos, own, mapping, contacts, clean_feet, glide)
    res.hips_pos = quat.rotate(A[None], res.hips_pos) + origin
    res.frame, res.tilt, res.facing = A, tilt, facing
    return res


def _retarget_upright(skel, local_rot, root_pos, rig, mapping, contacts, clean_feet, glide=False):
    """retarget() for a rig standing Y up and facing +Z (its own frame)."""
    T = local_rot.shape[0]
    N = len(rig.names)
    P, G = fk(skel, local_rot, root_pos)
    Q = alignments(skel, rig, mapping)
    by_bone = {rig.index(b): j for j, b in mapping.items()}
    W = np.zeros((T, N, 4))
    for i in range(N):
        if i in by_bone:
            jn = by_bone[i]
            W[:, i] = quat.mul(G[:, skel.index[jn]], quat.inv(Q[jn])[None])
        elif rig.parents[i] >= 0:
            W[:, i] = W[:, rig.parents[i]]
        else:
            W[:, i] = quat.identity((T,))
    hips = rig.index(mapping["Hips"])
    scale = leg_length(rig, mapping) / skel.leg_length()
    src_hips_height = skel.rest_hips_height()
    floor = rig_floor(rig, mapping)
    # horizontal travel scales with leg length; height with how high the rig's hips stand over its
    # soles in the dance's rest posture (a toe that points down at rest lies flat there), so feet
    # that touch the floor in the dance touch the rig's floor
    v_scale = (rig.heads[hips][1] - rig_floor(aligned_rest(rig, mapping, Q), mapping)) / src_hips_height
    hips_pos = np.empty_like(root_pos)
    hips_pos[:, [0, 2]] = rig.heads[hips][[0, 2]] + scale * root_pos[:, [0, 2]]
    hips_pos[:, 1] = floor + v_scale * root_pos[:, 1]
    if clean_feet and contacts is not None:
        W = _clean_feet(skel, G, rig, mapping, W, hips, hips_pos, contacts, floor,
                        scale * P if glide else None)
    qB = quat.from_matrix(rig.rest)
    basis = np.zeros((T, N, 4))
    for i in range(N):
        p = rig.parents[i]
        rel = W[:, i] if p < 0 else quat.mul(quat.inv(W[:, p]), W[:, i])
        basis[:, i] = quat.mul(quat.mul(quat.inv(qB[i])[None], rel), qB[i][None])
    return RetargetResult(quat.continuity(basis, axis=0), W, hips_pos, hips, scale, floor)


def _clean_feet(skel, G, rig, mapping, W, hips, hips_pos, contacts, floor, dance_pos=None):
    """Foot lock on the target: IK on its legs in rest-relative form, pinned where contacts say.
    dance_pos: None (pinned), or the dance's joint positions (T, J, 3) scaled to the rig, whose
    balls' (or ankles') horizontal glide in contact the target's follow: the target slides as
    far as the dance does, and only what the transfer adds is taken out."""
    rs = rig.rest_relative_skeleton()
    T = W.shape[0]
    local = np.zeros_like(W)
    for i, p in enumerate(rig.parents):
        local[:, i] = W[:, i] if p < 0 else quat.mul(quat.inv(W[:, p]), W[:, i])
    # fk of the rest-relative skeleton puts bone 0 at root_pos; the hips may sit below other roots
    root = hips_pos - rs.rest_positions()[hips]   # bone 0's head, with the chain above the hips at rest
    legs, hinges, glides = [], [], []
    for side in ("Left", "Right"):
        idx = [rig.index(mapping[side + n]) for n in ("UpLeg", "Leg", "Foot")]
        toe = rig.index(mapping[side + "Toe"]) if side + "Toe" in mapping else None
        legs.append(tuple(idx) + (toe,))
        if dance_pos is not None:
            glides.append(dance_pos[:, skel.index[side + ("Foot" if toe is None else "Toe")]])
        knee_src = G[:, skel.index[side + "Leg"]]
        hinges.append(quat.rotate(knee_src, np.broadcast_to([-1.0, 0.0, 0.0], (T, 3))))
    local = footlock.lock_feet(rs, local, root, contacts, floor=floor, legs=legs, hinges=hinges,
                               glides=glides if dance_pos is not None else None)
    _, Wn = fk(rs, local, root)
    return Wn


def world_positions(rig, result):
    """Target bone head positions (T, N, 3) in world space (core axes), from a result; rig as
    given to retarget()."""
    A = quat.identity() if result.frame is None else result.frame
    own = rig.rotated(quat.inv(A))
    rs = own.rest_relative_skeleton()
    local = np.zeros_like(result.world)
    for i, p in enumerate(own.parents):
        local[:, i] = result.world[:, i] if p < 0 else quat.mul(quat.inv(result.world[:, p]), result.world[:, i])
    hips_own = quat.rotate(quat.inv(A)[None], result.hips_pos)
    root = hips_own - rs.rest_positions()[result.hips]
    return quat.rotate(A[None, None], fk(rs, local, root)[0])
