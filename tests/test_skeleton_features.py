"""Skeleton FK, the position solver, features round trip, mirror."""
import numpy as np

from dance_synth_addon.core import features, quat
from dance_synth_addon.core import skeleton as S


def random_motion(T=120, seed=0):
    rng = np.random.default_rng(seed)
    skel = S.Skeleton.default()
    J = len(skel.names)
    w = np.cumsum(rng.normal(0, 0.05, (T, J, 3)), axis=0) * 0.3
    rot = quat.exp(w + rng.normal(0, 0.3, (1, J, 3)))
    root = np.zeros((T, 3))
    root[:, 0] = np.cumsum(rng.normal(0, 0.01, T))
    root[:, 2] = np.cumsum(rng.normal(0.01, 0.01, T))
    root[:, 1] = 0.9 + 0.03 * np.sin(np.arange(T) / 7)
    return skel, rot, root


def test_solver_reproduces_positions():
    """FK of the solved rotations reproduces the input joint positions (same bone lengths)."""
    skel, rot, root = random_motion()
    lm = S.landmarks_from_fk(skel, rot, root)
    q, r = S.solve_rotations(skel, lm)
    p1, _ = S.fk(skel, rot, root)
    p2, _ = S.fk(skel, q, r)
    assert np.abs(p1 - p2).max() < 1e-9
    # twist-carrying landmarks too: the hand's thumb side is recovered
    lm2 = S.landmarks_from_fk(skel, q, r)
    assert np.abs(lm2["LeftHandSide"] - lm["LeftHandSide"]).max() < 1e-9


def test_features_round_trip():
    """motion -> features -> motion: rotations and root path within 1e-9 (float64)."""
    skel, rot, root = random_motion(200, 1)
    x = features.encode(skel, rot, root, 30.0)
    assert x.shape == (200, features.layout(len(skel.names))["size"])
    h0 = features.heading_of(rot[:1, 0])[0]
    r2, p2, c = features.decode(skel, x, start_heading=h0, start_xz=(root[0, 0], root[0, 2]))
    dots = np.abs(np.sum(r2 * rot, axis=-1))
    assert np.all(dots > 1 - 1e-9)
    assert np.abs(p2 - root).max() < 1e-9
    assert set(np.unique(c)) <= {0.0, 1.0}


def test_layout_is_contiguous():
    lay = features.layout(21)
    spans = sorted(v for k, v in lay.items() if k != "size")
    assert spans[0][0] == 0 and spans[-1][1] == lay["size"]
    assert all(a[1] == b[0] for a, b in zip(spans, spans[1:]))


def test_mirror_is_an_involution_and_swaps_sides():
    skel, rot, root = random_motion(50, 2)
    q, p = features.mirror_motion(skel, rot, root)
    q2, p2 = features.mirror_motion(skel, q, p)
    assert np.all(np.abs(np.sum(q2 * rot, -1)) > 1 - 1e-12) and np.allclose(p2, root)
    pos, _ = S.fk(skel, rot, root)
    mpos, _ = S.fk(skel, q, p)
    i = skel.index
    assert np.allclose(mpos[:, i["RightHand"]], pos[:, i["LeftHand"]] * [-1, 1, 1], atol=1e-9)


def test_contacts_from_height_and_speed():
    skel = S.Skeleton.default()
    J = len(skel.names)
    T = 60
    rot = quat.identity((T, J))
    root = np.zeros((T, 3))
    root[:, 1] = -skel.rest_positions()[:, 1].min() + 0.01   # standing on the floor
    c = features.foot_contacts(skel, S.fk(skel, rot, root)[0], 30.0)
    assert c.mean() == 1.0
    root[:, 1] += 0.3                                        # floating
    assert features.foot_contacts(skel, S.fk(skel, rot, root)[0], 30.0).mean() == 0.0


def test_fk_update_of_a_subtree_equals_full_fk():
    """Changing a leg's and an arm's rotations, then updating those subtrees, gives full FK's numbers."""
    skel, rot, root = random_motion(seed=3)
    pos, grot = S.fk(skel, rot, root)
    _, other, _ = random_motion(seed=4)
    for top in ("LeftUpLeg", "RightForeArm"):
        j = skel.index[top]
        sub = [k for k in range(len(skel.names)) if k == j or j in _ancestors(skel, k)]
        rot[:, sub] = other[:, sub]
        S.fk_update(skel, rot, pos, grot, j)
    p2, g2 = S.fk(skel, rot, root)
    assert np.array_equal(pos, p2) and np.array_equal(grot, g2)
    assert not np.allclose(p2, S.fk(skel, random_motion(seed=3)[1], root)[0])   # the pose did change


def _ancestors(skel, k):
    out = []
    while skel.parents[k] >= 0:
        k = skel.parents[k]
        out.append(k)
    return out
