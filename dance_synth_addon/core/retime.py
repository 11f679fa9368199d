"""Resample a motion to another frame rate (the bake writes at the scene's fps): rotations by
slerp, root and contacts linearly (contacts re-thresholded)."""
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


def at_frames(local_rot, root_pos, frames, contacts=None):
    """The motion at fractional source-frame positions (n,), clipped to the take: rotations by
    slerp, the root linearly, contacts linearly and re-thresholded (None if not given)."""
    T = local_rot.shape[0]
    s = np.clip(np.asarray(frames, np.float64), 0.0, T - 1.0)
    i0 = np.minimum(np.floor(s).astype(np.int64), T - 1)
    i1 = np.minimum(i0 + 1, T - 1)
    a = s - i0
    q = quat.slerp(local_rot[i0], local_rot[i1], np.broadcast_to(a[:, None], (len(s), local_rot.shape[1])))
    p = root_pos[i0] * (1 - a[:, None]) + root_pos[i1] * a[:, None]
    c = None
    if contacts is not None:
        c = ((contacts[i0] * (1 - a[:, None]) + contacts[i1] * a[:, None]) >= 0.5).astype(np.float64)
    return quat.continuity(q, axis=0), p, c
