"""The stage: a take's slow wandering kept within the floor area its style's dances use.

A sampled take integrates its root velocity, and small biases add up: salsa takes drift 3-5 m
in 30 s where the real salsa dances stay within about 2 m. The root's horizontal path is split
into its slow part (Gaussian, STAGE_SIGMA_S) and the steps on top of it; the slow part's distance
from the start is kept as it is up to half the style's radius and eased into the radius beyond
it, the steps are kept. The correction moves the root slowly (the slow part's own speed at most),
and the foot lock, which runs after it, keeps the planted feet where they are.
"""
import numpy as np

from .melody import gaussian_smooth

STAGE_SIGMA_S = 2.0      # slower than this is wandering, faster is a step
KNEE = 0.5               # share of the radius left untouched


def slow_path(root_xz, fps):
    """(T, 2) the slow part of a horizontal root path."""
    return gaussian_smooth(np.asarray(root_xz, np.float64), STAGE_SIGMA_S * fps)


def ease(r, radius):
    """Distances r eased into radius: unchanged up to KNEE * radius, then approaching radius (C1)."""
    a = KNEE * radius
    span = radius - a
    return np.where(r <= a, r, a + span * np.tanh((r - a) / span))


PASSES = 8               # the eased path, smoothed again, is not quite the eased slow path: repeat


def keep_on_stage(root_pos, fps, radius):
    """root_pos (T, 3) with its slow horizontal wandering eased into `radius` (m) of where the slow
    path starts; radius None or <= 0: unchanged."""
    if radius is None or radius <= 0 or len(root_pos) < 2:
        return root_pos
    out = np.array(root_pos, dtype=np.float64, copy=True)
    for k in range(PASSES):
        slow = slow_path(out[:, [0, 2]], fps)
        d = slow - slow[0]
        r = np.linalg.norm(d, axis=-1)
        if r.max() <= (KNEE if k == 0 else 1.0) * radius:     # first pass: ease; then only what is still out
            break
        scale = np.where(r > 1e-9, ease(r, radius) / np.maximum(r, 1e-9), 1.0)
        out[:, [0, 2]] += d * (scale[:, None] - 1.0)
    return out


def stretch_travels(xz, fps, window_s=30.0):
    """How far a horizontal path (T, 2) gets from where each window_s stretch starts (stretches
    every 5 s; one for a path of at most window_s), as a list."""
    n = int(window_s * fps)
    starts = range(0, max(1, len(xz) - n + 1), int(5 * fps))
    return [float(np.linalg.norm(xz[a:a + n] - xz[a], axis=-1).max()) for a in starts]


def farthest(xz, fps, window_s=30.0):
    """The farthest a horizontal path (T, 2) gets from where a window_s stretch starts (max over
    stretches every 5 s)."""
    return max(stretch_travels(xz, fps, window_s))


def slow_travel(root_xz, fps, window_s=30.0):
    """farthest() of the slow path: what keep_on_stage bounds, measured on dances to set a style's
    radius."""
    return farthest(slow_path(root_xz, fps), fps, window_s)
