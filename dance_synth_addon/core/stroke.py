"""Stroke-to-keys for drawing the melody line: a mouse stroke (in Graph Editor view coordinates:
frame, value) becomes keys at every frame of its span, replacing only that span of the curve."""
import numpy as np

from .errors import MelodyError
from .melody import gaussian_smooth

SMOOTH_FRAMES = 1.5


def stroke_to_keys(xs, ys, smooth=SMOOTH_FRAMES):
    """Stroke points -> (N, 2) keys (frame, value) at whole frames over the stroke's span.

    Points are ordered by frame (a stroke that doubles back keeps its latest value per place),
    resampled to whole frames and lightly Gaussian-smoothed.
    """
    x = np.asarray(xs, dtype=np.float64).ravel()
    y = np.asarray(ys, dtype=np.float64).ravel()
    if x.size != y.size:
        raise MelodyError("stroke x and y differ in length")
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 2:
        raise MelodyError("the stroke needs at least two points")
    # keep the last sample drawn at each frame position
    order = np.argsort(x, kind="stable")
    x, y = x[order], y[order]
    first, last = np.ceil(x.min()), np.floor(x.max())
    if last - first < 1:
        raise MelodyError("the stroke spans less than two frames; drag left to right")
    frames = np.arange(first, last + 1)
    vals = np.interp(frames, x, y)
    vals = gaussian_smooth(vals, smooth)
    return np.column_stack([frames, vals])


def merge_keys(old, new):
    """Replace the keys of `old` (N, 2) inside new's frame span by `new` (M, 2); sorted result."""
    old = np.asarray(old, dtype=np.float64).reshape(-1, 2)
    new = np.asarray(new, dtype=np.float64).reshape(-1, 2)
    if new.size == 0:
        return old[np.argsort(old[:, 0], kind="stable")]
    lo, hi = new[:, 0].min(), new[:, 0].max()
    keep = old[(old[:, 0] < lo - 1e-6) | (old[:, 0] > hi + 1e-6)]
    out = np.concatenate([keep, new])
    return out[np.argsort(out[:, 0], kind="stable")]
