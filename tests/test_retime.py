"""core/retime.py: motion at fractional frames (the bake's fps change, Beat Sync's warp) against
scipy's rotation spline, exact at whole frames, and without the low-pass of a two-frame blend."""
import numpy as np
import pytest

from dance_synth_addon.core import quat, retime

R = pytest.importorskip("scipy.spatial.transform", reason="the reference is scipy's Rotation")


def _wxyz(r):
    return r.as_quat()[..., [3, 0, 1, 2]]


def _angle_deg(a, b):
    return np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)))


def _take(T=90, fps=30.0):
    t = np.arange(T) / fps
    rv = lambda t: np.stack([np.sin(2 * np.pi * 3 * t), 0.5 * np.cos(2 * np.pi * 5 * t), 0.8 * t], -1)
    rot = np.stack([_wxyz(R.Rotation.from_rotvec(rv(t))), _wxyz(R.Rotation.from_rotvec(0.3 * rv(t + 0.2)))], 1)
    rot[::3] *= -1                                     # sign flips a file may hold: the same rotations
    root = np.stack([np.sin(2 * np.pi * 2 * t), 0.9 + 0.05 * np.cos(2 * np.pi * 4 * t), 0.5 * t], -1)
    return rot, root, rv, fps


def test_whole_frames_are_the_frames_themselves():
    rot, root, _, _ = _take()
    frames = np.arange(len(rot), dtype=float)
    r2, p2, _ = retime.at_frames(rot, root, frames)
    assert np.allclose(_angle_deg(r2, rot), 0.0, atol=1e-5) and np.allclose(p2, root, atol=1e-12)


def test_between_frames_it_follows_the_motion_like_scipys_spline_not_a_blend():
    rot, root, rv, fps = _take()
    fr = np.linspace(1.0, len(rot) - 3.0, 301)
    got, _, _ = retime.at_frames(rot, root, fr)
    true = _wxyz(R.Rotation.from_rotvec(rv(fr / fps)))
    spline = _wxyz(R.RotationSpline(np.arange(len(rot)) / fps, R.Rotation.from_quat(rot[:, 0][:, [1, 2, 3, 0]]))(fr / fps))
    i0 = np.floor(fr).astype(int)
    blend = quat.slerp(rot[i0, 0], rot[i0 + 1, 0], fr - i0)
    err, err_blend, err_spline = (_angle_deg(x, true).max() for x in (got[:, 0], blend, spline))
    assert err < 0.25 * err_blend and err < 2.0 * err_spline, (err, err_blend, err_spline)
    assert _angle_deg(got[:, 0], spline).max() < 1.0
    assert np.allclose(np.linalg.norm(got, axis=-1), 1.0)


def test_a_half_frame_shift_keeps_a_5_hz_motion():
    """A time warp lands between frames; a two-frame blend there keeps cos(pi f / fps) of a motion
    at f: 87 % at 5 Hz, 50 % at 10 Hz (30 fps). The cubic keeps 97 % / 69 %."""
    fps, T = 30.0, 120
    t = np.arange(T) / fps
    root = np.stack([0.02 * np.sin(2 * np.pi * 5 * t), np.zeros(T), np.zeros(T)], -1)
    rot = np.tile(quat.identity((1,)), (T, 1, 1))
    _, p, _ = retime.at_frames(rot, root, np.arange(10, T - 10) + 0.5)
    assert np.ptp(p[:, 0]) > 0.95 * np.ptp(root[10:-10, 0])


def test_contacts_are_rethresholded_and_resample_keeps_the_duration():
    rot, root, _, fps = _take()
    c = np.zeros((len(rot), 2))
    c[30:60, 0] = 1.0
    _, _, c2 = retime.at_frames(rot, root, np.array([29.4, 29.6, 59.4, 59.6]), c)
    assert c2[:, 0].tolist() == [0.0, 1.0, 1.0, 0.0]
    r24, p24, c24 = retime.resample(rot, root, fps, 24.0, c)
    assert len(r24) == int((len(rot) - 1) / fps * 24.0 + 1e-6) + 1 and set(np.unique(c24)) <= {0.0, 1.0}
    same = retime.resample(rot, root, fps, fps)
    assert np.array_equal(same[0], rot) and same[0] is not rot
