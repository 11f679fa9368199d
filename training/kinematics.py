"""Torch twin of features.decode + skeleton.fk, and EDGE's PFC on it: differentiable joint positions
and the kinetic features of evaluate.kinetic_features, for training losses (the fine-tune's kinetic
term; a foot-contact term was tried and not shipped: docs/experiments.md; evaluate.pfc reads
FOOT_JOINTS from here). tests/test_training.py checks them against the numpy decode, fk,
evaluate.kinetic_features and evaluate.pfc."""
import torch

from dance_synth_addon.core import features
from dance_synth_addon.core.skeleton import FEET, TOES

FOOT_JOINTS = (FEET[0], TOES[0], FEET[1], TOES[1])   # the joints PFC reads, here and in evaluate.pfc


def _qmul(a, b):
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def _qrot(q, v):
    u = q[..., 1:]
    t = 2.0 * torch.cross(u, v, dim=-1)
    return v + q[..., :1] * t + torch.cross(u, t, dim=-1)


def _qexp(v):
    """Rotation vectors (..., 3) -> unit quaternions (quat.exp); the norm's eps keeps the gradient finite at 0."""
    angle = (v * v).sum(-1, keepdim=True).add(1e-12).sqrt()
    half = 0.5 * angle
    return torch.cat([torch.cos(half), torch.sin(half) / angle * v], -1)


def _yaw(h):
    z = torch.zeros_like(h)
    return torch.stack([torch.cos(0.5 * h), z, torch.sin(0.5 * h), z], -1)


def joint_positions(skel, x, joints=None):
    """Feature frames x (B, T, >= layout's contact start), not normalised -> (world positions (B, T, N, 3)
    of `joints` (names; default all, in skeleton order), root positions (B, T, 3)), the path integrated
    from heading 0 at (0, 0) in frame 0, as features.decode does."""
    J = len(skel.names)
    names = list(skel.names) if joints is None else list(joints)
    lay = features.layout(J)
    B, T = x.shape[:2]
    d = x[..., lay["root"][0]:lay["root"][1]]
    h = torch.cumsum(torch.cat([torch.zeros_like(d[:, :1, 0]), d[:, 1:, 0]], 1), 1)           # (B, T)
    rot = _qexp(x[..., lay["rot"][0]:lay["rot"][1]].reshape(B, T, J, 3))
    step = torch.stack([d[..., 1], torch.zeros_like(d[..., 1]), d[..., 2]], -1)[:, 1:]
    step = _qrot(_yaw(h[:, :-1]), step)
    xz = torch.cat([torch.zeros_like(step[:, :1]), torch.cumsum(step, 1)], 1)
    root = torch.stack([xz[..., 0], d[..., 3], xz[..., 2]], -1)
    need = set()
    for n in names:
        j = skel.index[n]
        while j >= 0:
            need.add(j)
            j = int(skel.parents[j])
    gr, gp = {}, {}
    for j in sorted(need):           # parents come before their children (skeleton.fk)
        p = int(skel.parents[j])
        if p < 0:
            gr[j], gp[j] = _qmul(_yaw(h), rot[:, :, j]), root
        else:
            off = torch.as_tensor(skel.offsets[j], dtype=x.dtype).expand(B, T, 3)
            gr[j] = _qmul(gr[p], rot[:, :, j])
            gp[j] = gp[p] + _qrot(gr[p], off)
    return torch.stack([gp[skel.index[n]] for n in names], 2), root


def foot_positions(skel, x):
    """joint_positions of FOOT_JOINTS."""
    return joint_positions(skel, x, FOOT_JOINTS)


def kinetic_features(pos, fps):
    """evaluate.kinetic_features per take: (B, T, J, 3) -> (B, 3J) per joint mean horizontal and vertical
    kinetic energy (unit mass) and mean acceleration magnitude."""
    v = (pos[:, 1:] - pos[:, :-1]) * fps
    a = (v[:, 1:] - v[:, :-1]) * fps
    kh = 0.5 * (v[..., 0] ** 2 + v[..., 2] ** 2).mean(1)
    kv = 0.5 * (v[..., 1] ** 2).mean(1)
    ae = (a * a).sum(-1).add(1e-12).sqrt().mean(1)
    return torch.cat([kh, kv, ae], -1)


def pfc(feet, root, fps):
    """evaluate.pfc per take (B,) from foot_positions' output (x 10^4, as EDGE reports it)."""
    dt = 1.0 / fps
    rv = (root[:, 1:] - root[:, :-1]) / dt
    ra = (rv[:, 1:] - rv[:, :-1]) / dt
    ra = torch.stack([ra[..., 0], ra[..., 1].clamp(min=0.0), ra[..., 2]], -1)
    ra = (ra * ra).sum(-1).add(1e-12).sqrt()
    ra = ra / ra.max(1, keepdim=True).values.clamp(min=1e-12)
    f = feet[..., [0, 2]]
    df = f[:, 2:] - f[:, 1:-1]
    fv = (df * df).sum(-1).add(1e-12).sqrt()                                               # (B, T-2, 4)
    left, right = torch.minimum(fv[..., 0], fv[..., 1]), torch.minimum(fv[..., 2], fv[..., 3])
    return (left * right * ra).mean(1) * 1e4

