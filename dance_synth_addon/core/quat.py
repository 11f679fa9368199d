"""Quaternion and exp-map math on arrays: the one implementation the project uses.

Quaternions are (..., 4) float arrays in (w, x, y, z) order (Blender's order), unit length.
Vectors are (..., 3). Every function broadcasts over leading axes. Angles are radians unless
a name says degrees.
"""
import numpy as np

_EPS = 1e-8


def normalize(q):
    """(..., 4) -> (..., 4) unit quaternions."""
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), _EPS)


def identity(shape=()):
    q = np.zeros(tuple(shape) + (4,))
    q[..., 0] = 1.0
    return q


def mul(a, b):
    """Hamilton product a*b (apply b first, then a)."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def inv(q):
    """Inverse of a unit quaternion (its conjugate)."""
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def cross(a, b):
    """a x b over the last axis (..., 3): np.cross's products and differences, without its axis
    handling (a third less time on the (T, 3) arrays of FK and IK; the same floats)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def rotate(q, v):
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def from_axis_angle(axis, angle):
    """axis (..., 3) unit, angle (...) radians -> (..., 4)."""
    half = 0.5 * np.asarray(angle)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def exp(v):
    """Exp map: rotation vector (..., 3) (axis * angle) -> unit quaternion (..., 4)."""
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x without a 0/0 at the identity (Taylor for small angles)
    small = angle < 1e-6
    safe = np.where(small, 1.0, angle)
    k = np.where(small, 0.5 - angle ** 2 / 48.0, np.sin(half) / safe)
    return np.concatenate([np.cos(half), k * v], axis=-1)


def log(q):
    """Log map: unit quaternion (..., 4) -> rotation vector (..., 3), angle in [0, pi]."""
    q = np.where(q[..., :1] < 0, -q, q)  # shortest arc
    w = np.clip(q[..., :1], -1.0, 1.0)
    s = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, w)
    small = s < 1e-7
    k = np.where(small, 2.0 / np.maximum(w, _EPS), angle / np.where(small, 1.0, s))
    return k * q[..., 1:]


def to_axis_angle(q):
    """Unit quaternions (..., 4) -> (angle (...,) in [0, pi], unit axis (..., 3)); the axis of a zero
    rotation is +Y (Blender's default for AXIS_ANGLE)."""
    v = log(q)
    angle = np.linalg.norm(v, axis=-1)
    axis = np.where(angle[..., None] > 1e-9, v / np.maximum(angle[..., None], 1e-9), np.array([0.0, 1.0, 0.0]))
    return angle, axis


_AXES = {"X": np.array([1.0, 0, 0]), "Y": np.array([0, 1.0, 0]), "Z": np.array([0, 0, 1.0])}


def from_euler_degrees(angles, order):
    """BVH-style Euler angles -> quaternions.

    angles (..., 3) in degrees, in channel order `order` (e.g. "ZXY"); the rotation is
    R = R_order[0] * R_order[1] * R_order[2] (intrinsic, as BVH applies channels).
    """
    rad = np.deg2rad(angles)
    q = None
    for i, axis in enumerate(order):
        qi = from_axis_angle(np.broadcast_to(_AXES[axis], rad.shape), rad[..., i])
        q = qi if q is None else mul(q, qi)
    return q


def to_euler_degrees(q, order):
    """Inverse of from_euler_degrees for the orders BVH uses (all six Tait-Bryan orders)."""
    m = to_matrix(q)
    i, j, k = ("XYZ".index(a) for a in order)
    # R = Ri(a) Rj(b) Rk(c); parity of the permutation sets the signs.
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    b = np.arcsin(np.clip(sign * m[..., i, k], -1.0, 1.0))
    a = np.arctan2(-sign * m[..., j, k], m[..., k, k])
    c = np.arctan2(-sign * m[..., i, j], m[..., i, i])
    gimbal = np.abs(np.cos(b)) < 1e-6
    if np.any(gimbal):
        a_g = np.arctan2(sign * m[..., k, j], m[..., j, j])
        a = np.where(gimbal, a_g, a)
        c = np.where(gimbal, 0.0, c)
    return np.rad2deg(np.stack([a, b, c], axis=-1))


def to_matrix(q):
    """(..., 4) -> (..., 3, 3) rotation matrices (column vectors: v' = M v)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], axis=-2)


def from_matrix(m):
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (w >= 0)."""
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    # Four candidate formulas; pick the numerically largest denominator per element.
    cands = np.stack([
        np.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
        np.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22, m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0]], -1),
        np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 - m00 + m11 - m22, m[..., 1, 2] + m[..., 2, 1]], -1),
        np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1], 1 - m00 - m11 + m22], -1),
    ], axis=-2)
    pick = np.argmax(np.stack([tr, m00, m11, m22], -1), axis=-1)
    q = np.take_along_axis(cands, pick[..., None, None], axis=-2)[..., 0, :]
    q = normalize(q)
    return np.where(q[..., :1] < 0, -q, q)


def between(u, v):
    """Shortest-arc rotation taking direction u to direction v, both (..., 3)."""
    u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), _EPS)
    v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), _EPS)
    c = cross(u, v)
    w = 1.0 + np.sum(u * v, axis=-1, keepdims=True)
    # Opposite vectors: rotate pi about any axis perpendicular to u.
    opp = w[..., 0] < 1e-8
    if np.any(opp):
        alt = cross(u, np.array([1.0, 0, 0]))
        alt = np.where(np.linalg.norm(alt, axis=-1, keepdims=True) < 1e-6, cross(u, np.array([0, 1.0, 0])), alt)
        c = np.where(opp[..., None], alt, c)
    return normalize(np.concatenate([w, c], axis=-1))


def yaw(q):
    """Heading angle about +Y (the up-axis of core) of each rotation's forward (+Z) axis."""
    f = rotate(q, np.array([0.0, 0.0, 1.0]))
    return np.arctan2(f[..., 0], f[..., 2])


def from_yaw(angle):
    """Rotation about +Y by angle (...) radians -> (..., 4)."""
    return from_axis_angle(np.broadcast_to(np.array([0.0, 1.0, 0.0]), np.shape(angle) + (3,)), angle)


def continuity(q, axis=0):
    """Flip signs along `axis` so consecutive quaternions lie in one hemisphere (for interpolation)."""
    q = np.moveaxis(np.array(q, copy=True), axis, 0)
    if q.shape[0] < 2:
        return np.moveaxis(q, 0, axis)
    # frame t is flipped iff an odd number of the original neighbour dots up to t are negative
    # (negating is exact, so this is the frame-by-frame rule), unless a dot is exactly 0, which
    # resets the sign chain there: then frame by frame
    d = np.sum(q[1:] * q[:-1], axis=-1)
    if np.any(d == 0):
        for t in range(1, q.shape[0]):
            q[t][np.sum(q[t] * q[t - 1], axis=-1) < 0] *= -1
    else:
        odd = np.logical_xor.accumulate(d < 0, axis=0)
        q[1:][odd] *= -1
    return np.moveaxis(q, 0, axis)


def slerp(a, b, t):
    """Spherical interpolation between unit quaternions a and b at t (broadcast, (...) or scalar)."""
    t = np.asarray(t, dtype=float)[..., None]
    d = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(d < 0, -b, b)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(theta)
    near = s < 1e-6
    ss = np.where(near, 1.0, s)
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / ss)
    wb = np.where(near, t, np.sin(t * theta) / ss)
    return normalize(wa * a + wb * b)
