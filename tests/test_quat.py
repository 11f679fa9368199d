"""core.quat against scipy's Rotation (an independent reference)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation as R

from dance_synth_addon.core import quat

rng = np.random.default_rng(0)


def to_scipy(q):
    return R.from_quat(np.concatenate([q[..., 1:], q[..., :1]], -1))


def from_scipy(r):
    x = r.as_quat()
    return np.concatenate([x[..., 3:], x[..., :3]], -1)


def same_rot(a, b, tol=1e-10):
    return np.all(np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1)) < tol)


def rand_q(n):
    return from_scipy(R.random(n, random_state=1))


def test_mul_rotate_inv():
    a, b = rand_q(200), rand_q(200)[::-1].copy()
    assert same_rot(quat.mul(a, b), from_scipy(to_scipy(a) * to_scipy(b)))
    v = rng.normal(size=(200, 3))
    assert np.allclose(quat.rotate(a, v), to_scipy(a).apply(v), atol=1e-12)
    assert same_rot(quat.inv(a), from_scipy(to_scipy(a).inv()))


def test_exp_log():
    v = rng.normal(0, 1.2, (300, 3))
    v[:5] *= 1e-9  # near the identity
    q = quat.exp(v)
    assert same_rot(q, from_scipy(R.from_rotvec(v)))
    back = quat.log(q)
    assert np.allclose(R.from_rotvec(back).as_matrix(), R.from_rotvec(v).as_matrix(), atol=1e-10)


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_euler_both_ways(order):
    e = rng.uniform(-170, 170, (300, 3))
    e[:, 1] = rng.uniform(-85, 85, 300)
    q = quat.from_euler_degrees(e, order)
    assert same_rot(q, from_scipy(R.from_euler(order, e, degrees=True)))
    assert np.allclose(quat.to_euler_degrees(q, order), e, atol=1e-8)


def test_matrix_round_trip():
    q = rand_q(300)
    m = quat.to_matrix(q)
    assert np.allclose(m, to_scipy(q).as_matrix(), atol=1e-12)
    assert same_rot(quat.from_matrix(m), q, 1e-9)


def test_between_and_yaw():
    u, v = rng.normal(size=(100, 3)), rng.normal(size=(100, 3))
    q = quat.between(u, v)
    un = u / np.linalg.norm(u, axis=1, keepdims=True)
    vn = v / np.linalg.norm(v, axis=1, keepdims=True)
    assert np.allclose(quat.rotate(q, un), vn, atol=1e-10)
    assert np.allclose(quat.rotate(quat.between(un, -un), un), -un, atol=1e-10)
    a = rng.uniform(-3, 3, 50)
    assert np.allclose(quat.yaw(quat.from_yaw(a)), a)


def test_slerp_matches_scipy():
    from scipy.spatial.transform import Slerp
    a, b = rand_q(1)[0], rand_q(2)[1]
    s = Slerp([0, 1], to_scipy(np.stack([a, b])))
    t = np.linspace(0, 1, 11)
    assert same_rot(quat.slerp(a[None], b[None], t), from_scipy(s(t)), 1e-9)


def _continuity_frame_by_frame(q):
    q = np.array(q, copy=True)
    for t in range(1, len(q)):
        q[t][np.sum(q[t] * q[t - 1], axis=-1) < 0] *= -1
    return q


def test_continuity_is_the_frame_by_frame_rule():
    rng = np.random.default_rng(3)
    # a smooth rotation track, each frame's sign drawn at random, 3 joints
    track = R.from_rotvec(np.cumsum(rng.normal(0, 0.3, (400, 3, 3)), axis=0).reshape(-1, 3))
    q = from_scipy(track).reshape(400, 3, 4)
    q *= rng.choice([-1.0, 1.0], (400, 3, 1))
    out = quat.continuity(q, axis=0)
    np.testing.assert_array_equal(out, _continuity_frame_by_frame(q))
    assert np.all(np.sum(out[1:] * out[:-1], axis=-1) >= 0)
    np.testing.assert_allclose(np.abs(out), np.abs(q))           # only signs change
    # along another axis, and with an exactly orthogonal neighbour (a dot of 0 resets the chain)
    np.testing.assert_array_equal(quat.continuity(np.swapaxes(q, 0, 1), axis=1), np.swapaxes(out, 0, 1))
    z = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, -0.6, 0.8, 0], [0, 0.6, -0.8, 0]])
    np.testing.assert_array_equal(quat.continuity(z), _continuity_frame_by_frame(z))
    assert quat.continuity(q[:1]).shape == (1, 3, 4)


def test_cross_is_numpys_cross_bit_for_bit():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(50, 7, 3)), rng.normal(size=(50, 7, 3))
    assert np.array_equal(quat.cross(a, b), np.cross(a, b))
    assert np.array_equal(quat.cross(a[:, 0], np.array([1.0, -2.0, 0.5])), np.cross(a[:, 0], [1.0, -2.0, 0.5]))


def test_axis_angle_matches_scipy():
    q = rand_q(50)
    angle, axis = quat.to_axis_angle(q)
    rv = to_scipy(q).as_rotvec()
    assert np.allclose(angle, np.linalg.norm(rv, axis=-1), atol=1e-9)
    assert np.allclose(axis * angle[:, None], rv, atol=1e-9)
    a0, x0 = quat.to_axis_angle(quat.identity((2,)))
    assert np.allclose(a0, 0) and np.allclose(x0, [0, 1, 0])
