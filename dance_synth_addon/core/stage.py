"""The stage: a take kept within the floor area its style's dances use.

A sampled take integrates its root velocity, and small biases add up: salsa takes drift 4-15 m
in 30 s where the real salsa dances stay within about 2.7 m. The root's horizontal path is split
into its slow part (Gaussian, STAGE_SIGMA_S) and the steps on top of it. The radius bounds the
hips themselves (what a take's travel measures): the slow part's distance from the start is kept
as it is up to half its allowance and eased into it beyond, the allowance being the radius less
how far the steps around that moment reach outward (salsa's steps go 1-2 m off their slow path:
easing the slow part into the radius alone left takes 2.4-3.5 m out). The steps are kept. The
correction moves the root slowly (at about the slow part's own speed), never at the first frame,
and the foot lock, which runs after it, keeps the planted feet where they are.
"""
import numpy as np

from .melody import gaussian_smooth, running_max

STAGE_SIGMA_S = 2.0      # slower than this is wandering, faster is a step
KNEE = 0.5               # share of the allowance left untouched


def slow_path(root_xz, fps):
    """(T, 2) the slow part of a horizontal root path."""
    return gaussian_smooth(np.asarray(root_xz, np.float64), STAGE_SIGMA_S * fps)


def ease(r, radius):
    """Distances r eased into radius: unchanged up to KNEE * radius, then approaching radius (C1)."""
    a = KNEE * radius
    span = radius - a
    return np.where(r <= a, r, a + span * np.tanh((r - a) / span))


PASSES = 8               # the eased path, smoothed again, is not quite the eased slow path: repeat
FLOOR = 0.25             # the slow part's allowance never below this share of the radius


def allowance(f, d, r, radius, fps):
    """(T,) how far the slow part may be from the start so that the hips stay within `radius`: the
    radius less the steps' outward reach (their running maximum over +-2 STAGE_SIGMA_S, smoothed
    like the slow part, so the allowance changes as slowly as it), softly floored at FLOOR.
    f (T, 2): the steps (path less slow part); d (T, 2), r (T,): the slow part from the start."""
    u = d / np.maximum(r, 1e-9)[:, None]
    f_out = (f * u).sum(-1)
    f_side2 = np.maximum(0.0, (f * f).sum(-1) - f_out ** 2)
    # the hips are within radius where (r + f_out)^2 + f_side^2 <= radius^2
    need = np.maximum(0.0, radius + f_out - np.sqrt(np.maximum(radius ** 2 - f_side2, 0.0)))
    half = int(round(2 * STAGE_SIGMA_S * fps))
    reach = gaussian_smooth(running_max(need, half), STAGE_SIGMA_S * fps)
    span = (1.0 - FLOOR) * radius
    return radius - span * np.tanh(reach / span)        # smooth: a hard floor would kink the path


def keep_on_stage(root_pos, fps, radius):
    """root_pos (T, 3) with its slow horizontal wandering eased so that the hips stay within
    `radius` (m) of where the take starts; radius None or <= 0: unchanged."""
    if radius is None or radius <= 0 or len(root_pos) < 2:
        return root_pos
    out = np.array(root_pos, dtype=np.float64, copy=True)
    start = out[0, [0, 2]].copy()
    for k in range(PASSES):
        xz = out[:, [0, 2]]
        # the slow part laid from the start: frame 0 never moves (a continuation joins there),
        # and where a take sets off fast, the smoothing's lag at the start counts as a step
        slow = slow_path(xz, fps)
        slow += start - slow[0]
        d = slow - start
        r = np.linalg.norm(d, axis=-1)
        allowed = allowance(xz - slow, d, r, radius, fps)
        if k == 0 and (r <= KNEE * allowed).all():     # nothing to ease
            break
        # then again while the slow part or the hips are still out (the allowance is smoothed, so
        # a short step's peak can still reach past the radius)
        if k > 0 and (r <= allowed).all() and np.linalg.norm(xz - start, axis=-1).max() <= radius:
            break
        scale = np.where(r > 1e-9, ease(r, allowed) / np.maximum(r, 1e-9), 1.0)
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
    """farthest() of the slow path (the wandering without the steps)."""
    return farthest(slow_path(root_xz, fps), fps, window_s)
