"""Rest-pose aware retargeting math (no bpy): a Motion on the dance skeleton -> bone-space
rotations and root translation for any target rig, described by its rest pose.

Everything runs in core's frame (Y up). For each mapped target bone b (dance joint j):
  Q_b  = shortest rotation taking j's rest bone direction to b's rest bone direction
  W_b  = G_j(t) * Q_b^-1            (b's world rotation relative to its rest)
  basis_b = B_b^-1 * (W_parent^-1 W_b) * B_b   (B_b: b's rest orientation)
so each target bone points where its dance bone points, whatever the rig's rest pose (T or A).
Unmapped bones keep their rest pose relative to their parent. Root translation is scaled by
the ratio of leg lengths.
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


def rig_floor(rig, mapping):
    """Height of the rig's soles in its rest pose: the lowest foot/toe head or toe tail."""
    ys = []
    for side in ("Left", "Right"):
        for n in ("Foot", "Toe"):
            if side + n in mapping:
                i = rig.index(mapping[side + n])
                ys += [rig.heads[i][1]] + ([rig.tails[i][1]] if n == "Toe" else [])
    return float(min(ys))


def leg_length(rig, mapping, side="Left"):
    h, k, a = (rig.heads[rig.index(mapping[side + n])] for n in ("UpLeg", "Leg", "Foot"))
    return float(np.linalg.norm(k - h) + np.linalg.norm(a - k))


@dataclass
class RetargetResult:
    basis: np.ndarray        # (T, N, 4) bone-space rotations of every target bone
    world: np.ndarray        # (T, N, 4) rotations relative to rest (core frame)
    hips_pos: np.ndarray     # (T, 3) target hips head position, armature space (core frame)
    hips: int                # index of the target hips bone
    scale: float             # target leg length / dance leg length
    floor: float             # the target's floor height (core y)


def retarget(skel, local_rot, root_pos, rig, mapping, contacts=None, clean_feet=False):
    """Dance motion -> RetargetResult for `rig`. mapping: dance joint -> target bone name."""
    T = local_rot.shape[0]
    N = len(rig.names)
    _, G = fk(skel, local_rot, root_pos)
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
    # horizontal travel scales with leg length; height with the rig's own hips height over its floor,
    # so feet that touch the floor in the dance touch the rig's floor
    v_scale = (rig.heads[hips][1] - floor) / src_hips_height
    hips_pos = np.empty_like(root_pos)
    hips_pos[:, [0, 2]] = rig.heads[hips][[0, 2]] + scale * root_pos[:, [0, 2]]
    hips_pos[:, 1] = floor + v_scale * root_pos[:, 1]
    if clean_feet and contacts is not None:
        W = _clean_feet(skel, G, rig, mapping, W, hips, hips_pos, contacts, floor)
    qB = quat.from_matrix(rig.rest)
    basis = np.zeros((T, N, 4))
    for i in range(N):
        p = rig.parents[i]
        rel = W[:, i] if p < 0 else quat.mul(quat.inv(W[:, p]), W[:, i])
        basis[:, i] = quat.mul(quat.mul(quat.inv(qB[i])[None], rel), qB[i][None])
    return RetargetResult(quat.continuity(basis, axis=0), W, hips_pos, hips, scale, floor)


def _clean_feet(skel, G, rig, mapping, W, hips, hips_pos, contacts, floor):
    """Foot lock on the target: IK on its legs in rest-relative form, pinned where contacts say."""
    rs = rig.rest_relative_skeleton()
    T = W.shape[0]
    local = np.zeros_like(W)
    for i, p in enumerate(rig.parents):
        local[:, i] = W[:, i] if p < 0 else quat.mul(quat.inv(W[:, p]), W[:, i])
    # fk of the rest-relative skeleton puts bone 0 at root_pos; the hips may sit below other roots
    root = hips_pos - rs.rest_positions()[hips]   # bone 0's head, with the chain above the hips at rest
    legs, hinges = [], []
    for side in ("Left", "Right"):
        idx = [rig.index(mapping[side + n]) for n in ("UpLeg", "Leg", "Foot")]
        toe = rig.index(mapping[side + "Toe"]) if side + "Toe" in mapping else None
        legs.append(tuple(idx) + (toe,))
        knee_src = G[:, skel.index[side + "Leg"]]
        hinges.append(quat.rotate(knee_src, np.broadcast_to([-1.0, 0.0, 0.0], (T, 3))))
    local = footlock.lock_feet(rs, local, root, contacts, floor=floor, legs=legs, hinges=hinges)
    _, Wn = fk(rs, local, root)
    return Wn


def world_positions(rig, result):
    """Target bone head positions (T, N, 3) in armature space (core frame), from a result."""
    rs = rig.rest_relative_skeleton()
    local = np.zeros_like(result.world)
    for i, p in enumerate(rig.parents):
        local[:, i] = result.world[:, i] if p < 0 else quat.mul(quat.inv(result.world[:, p]), result.world[:, i])
    root = result.hips_pos - rs.rest_positions()[result.hips]
    return fk(rs, local, root)[0]
