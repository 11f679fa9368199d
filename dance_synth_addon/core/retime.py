"""Resample a motion to another frame rate (the bake writes at the scene's fps) or at any
fractional frame positions (Beat Sync's time warp): rotations and root by Catmull-Rom cubics,
contacts linearly (re-thresholded)."""
import numpy as np

from . import quat


def frame_times(n_frames, fps_in, fps_out):
    """Source-frame positions (float) of each output frame, covering the same duration."""
    duration = (n_frames - 1) / fps_in
    n_out = int(np.floor(duration * fps_out + 1e-6)) + 1
    return np.arange(n_out) * (fps_in / fps_out)


def resample(local_rot, root_pos, fps_in, fps_out, contacts=None):
    """local_rot (T, J, 4), root_pos (T, 3) at fps_in -> same at fps_out (and contacts (T2, C))."""
    if abs(fps_in - fps_out) < 1e-9:
        return local_rot.copy(), root_pos.copy(), None if contacts is None else contacts.copy()
    return at_frames(local_rot, root_pos, frame_times(local_rot.shape[0], fps_in, fps_out), contacts)


def catmull_rom_weights(a):
    """(n, 4) weights of the points before, at, after and two after frame i0 for the uniform
    Catmull-Rom cubic at fraction a (n,) of the way from i0 to i0 + 1: through the frames, with
    their central-difference slopes."""
    a = np.asarray(a, np.float64)[:, None]
    a2, a3 = a * a, a * a * a
    return 0.5 * np.concatenate([-a3 + 2 * a2 - a, 3 * a3 - 5 * a2 + 2, -3 * a3 + 4 * a2 + a, a3 - a2], axis=1)


def at_frames(local_rot, root_pos, frames, contacts=None):
    """The motion at fractional source-frame positions (n,), clipped to the take: the root and the
    rotations by Catmull-Rom cubics through the neighbouring four frames (rotations in the tangent
    space of frame i0: the log of each neighbour relative to it), contacts linearly and
    re-thresholded (None if not given). A linear or slerp blend would average two frames wherever
    a position falls between them, a low-pass that changes from frame to frame under a time warp
    (half of a 10 Hz motion gone at half-way)."""
    T = local_rot.shape[0]
    s = np.clip(np.asarray(frames, np.float64), 0.0, T - 1.0)
    i0 = np.minimum(np.floor(s).astype(np.int64), T - 1)
    a = s - i0
    idx = np.clip(i0[:, None] + np.arange(-1, 3)[None, :], 0, T - 1)               # (n, 4)
    w = catmull_rom_weights(a)                                                     # (n, 4)
    p = np.einsum("nk,nkc->nc", w, root_pos[idx])
    q = quat.continuity(local_rot, axis=0)
    # the neighbours' logs once per source frame used (an fps change reuses each for several)
    src, back = np.unique(i0, return_inverse=True)
    nb = np.clip(src[:, None] + np.array([-1, 1, 2])[None, :], 0, T - 1)           # (u, 3)
    rel = quat.log(quat.mul(quat.inv(q[src])[:, None], q[nb]))                     # (u, 3, J, 3)
    v = np.einsum("nk,nkjc->njc", w[:, [0, 2, 3]], rel[back])                      # frame i0's own log is 0
    out = quat.mul(q[i0], quat.exp(v))
    c = None
    if contacts is not None:
        i1 = np.minimum(i0 + 1, T - 1)
        c = ((contacts[i0] * (1 - a[:, None]) + contacts[i1] * a[:, None]) >= 0.5).astype(np.float64)
    return quat.continuity(quat.normalize(out), axis=0), p, c
