"""Jitter filter: a take's generated frames smoothed (zero-phase Gaussian in time) just enough that
its share of joint-velocity power at 7-15 Hz comes down to its style's real dances'.

Measured on the bundled weights, sampled takes carry 2-10x the training dances' share there (rumba
10x, waltz 2-4x; salsa and modern are at or under it) and it is what sets rumba and waltz apart
from their dances in FID_k. The width is chosen per take from its own spectrum: the Gaussian of
sigma frames passes power at f by its kernel's squared response, so the share after smoothing is
predicted from the take's spectrum without re-running the skeleton, and bisected to the target.
A take at or under the target is left as it is; sigma is capped at MAX_SIGMA frames so a take
never loses its beat-scale motion. The seed frames are real data and stay as they were (the
seam's inertialization runs after this).
"""
import numpy as np

from . import melody, quat
from .skeleton import fk

BAND_HZ = (7.0, 15.0)      # the jitter band
FLOOR_HZ = 0.2             # power under this (the slow drift) is not part of the total
MAX_SIGMA = 1.5            # frames


def velocity_spectrum(pos, fps):
    """World positions (T, J, 3) -> (frequencies (Hz), joint-velocity power summed over joints)."""
    v = np.diff(np.asarray(pos, np.float64), axis=0) * fps
    P = (np.abs(np.fft.rfft(v - v.mean(axis=0), axis=0)) ** 2).sum(axis=(1, 2))
    return np.fft.rfftfreq(len(v), 1.0 / fps), P


def band_share(f, P, fps, sigma=0.0):
    """Share of the power (over FLOOR_HZ) in BAND_HZ, after gaussian_smooth at sigma frames (its
    sampled kernel's power response, |sum_k w_k cos(2 pi f k / fps)|^2)."""
    w = P
    if sigma > 0:
        k = melody.gaussian_kernel(sigma)
        lag = np.arange(len(k)) - len(k) // 2
        w = P * (np.cos(2.0 * np.pi * np.outer(f, lag) / fps) @ k) ** 2
    total = w[f > FLOOR_HZ].sum()
    return float(w[(f > BAND_HZ[0]) & (f < BAND_HZ[1])].sum() / total) if total > 0 else 0.0


def jitter_share(pos, fps):
    """The share of a motion's joint-velocity power in the jitter band (training/calibrate.py
    stores each style's median over its training dances)."""
    return band_share(*velocity_spectrum(pos, fps), fps)


def width_for(pos, fps, target):
    """Gaussian sigma (frames, 0..MAX_SIGMA) that brings the motion's share down to target."""
    if len(pos) < 16:
        return 0.0
    f, P = velocity_spectrum(pos, fps)
    if band_share(f, P, fps) <= target:
        return 0.0
    if band_share(f, P, fps, MAX_SIGMA) > target:
        return MAX_SIGMA
    lo, hi = 0.0, MAX_SIGMA
    for _ in range(24):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if band_share(f, P, fps, mid) > target else (lo, mid)
    return hi


def smooth(local_rot, root_pos, start, sigma):
    """Frames from `start` on smoothed by a Gaussian of sigma frames (quaternions made continuous,
    filtered per component, renormalised); the frames before stay. -> (rot, root), new arrays."""
    rot = quat.continuity(local_rot, axis=0)
    root = np.array(root_pos, np.float64, copy=True)
    if sigma <= 0:
        return rot, root
    T = rot.shape[0]
    r = melody.gaussian_smooth(rot.reshape(T, -1), sigma).reshape(rot.shape)
    rot[start:] = quat.normalize(r[start:])
    root[start:] = melody.gaussian_smooth(root, sigma)[start:]
    return rot, root


def dejitter(skel, local_rot, root_pos, fps, start, target):
    """-> (rot, root, sigma): the take with its frames from `start` smoothed down to the style's
    jitter share `target`."""
    pos = fk(skel, local_rot, root_pos)[0]
    sigma = width_for(pos[start:], fps, target)
    rot, root = smooth(local_rot, root_pos, start, sigma)
    return rot, root, sigma
