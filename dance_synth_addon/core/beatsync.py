"""Beat sync: a generated take time-warped so that its motion beats (the local minima of its joint
speed, as Bailando's beat-alignment score reads them) land on the music's beats, within a bounded
local tempo change. Poses are only re-timed (slerp between neighbouring frames), which lets a
planted foot drift a little: synth locks the feet after the warp, not before it.

The training dances are only weakly locked to their music's beats (DESIGN.md), so the model
cannot learn it; the warp adds it after sampling. The take's own step rate picks the ratio to the
music: a step on every beat, every other beat, or every half beat, whichever is nearest.
"""
import numpy as np

from . import melody, retime

MAX_STRETCH = 1.25        # local tempo change at most 25 % faster or slower
BEAT_SMOOTH_S = 5.0 / 60.0   # Bailando smooths the joint speed with sigma = 5 frames at 60 fps
RATIOS = (0.5, 1.0, 2.0)  # music beats per motion beat the warp may choose


def motion_beats(pos, fps):
    """Motion beat times (s) of world positions (T, J, 3): local minima of the mean joint speed,
    Gaussian-smoothed (Bailando)."""
    v = np.linalg.norm(np.diff(pos, axis=0), axis=-1).mean(-1)
    v = melody.gaussian_smooth(v, BEAT_SMOOTH_S * fps)
    k = np.where((v[1:-1] < v[:-2]) & (v[1:-1] < v[2:]))[0] + 1
    return (k + 1) / fps


def target_beats(music_beats, motion_b):
    """The music beats the motion should step on: every beat, every other one, or the half beats
    too, whichever rate is nearest the take's own step rate. -> (times, ratio)."""
    mb = np.asarray(music_beats, np.float64)
    if len(mb) < 2 or len(motion_b) < 2:
        return mb, 1.0
    period = float(np.median(np.diff(mb)))
    own = float(np.median(np.diff(motion_b)))
    ratio = min(RATIOS, key=lambda r: abs(np.log(own / (period * r))))
    if ratio == 2.0:
        return mb[::2], ratio
    if ratio == 0.5:
        mids = (mb[:-1] + mb[1:]) / 2
        return np.sort(np.concatenate([mb, mids])), ratio
    return mb, ratio


def warp_map(motion_b, music_b, duration, start=0.0, max_stretch=None):
    """Anchors (out times, motion times), both increasing, from (0, 0) to (duration, duration): each
    target beat after `start` takes the nearest unused motion beat within half a beat, dropped when
    the local stretch would exceed max_stretch."""
    max_stretch = MAX_STRETCH if max_stretch is None else max_stretch
    tau, src = [0.0, start], [0.0, start]
    if start <= 0:
        tau, src = [0.0], [0.0]
    mo = np.asarray(motion_b, np.float64)
    mb = np.asarray(music_b, np.float64)
    half = 0.5 * float(np.median(np.diff(mb))) if len(mb) > 1 else 0.25
    used = -np.inf
    for b in mb:
        if b <= start + 0.2 or b >= duration - 0.2:
            continue
        c = mo[(mo > used) & (np.abs(mo - b) < half)]
        if not len(c):
            continue
        a = float(c[np.argmin(np.abs(c - b))])
        slope = (a - src[-1]) / max(b - tau[-1], 1e-9)
        if 1.0 / max_stretch <= slope <= max_stretch:
            tau.append(float(b))
            src.append(a)
            used = a
    slope_end = (duration - src[-1]) / max(duration - tau[-1], 1e-9)
    while len(tau) > 1 and not (1.0 / max_stretch <= slope_end <= max_stretch):
        tau.pop()
        src.pop()
        slope_end = (duration - src[-1]) / max(duration - tau[-1], 1e-9)
    tau.append(duration)
    src.append(duration)
    return np.array(tau), np.array(src)


def pchip(x, y, xq):
    """Monotone piecewise-cubic interpolation (Fritsch-Carlson), so the warp's local tempo changes
    smoothly between anchors and never runs backwards."""
    x, y, xq = np.asarray(x, float), np.asarray(y, float), np.asarray(xq, float)
    h = np.diff(x)
    d = np.diff(y) / h
    m = np.zeros_like(y)
    if len(x) > 2:
        w1, w2 = 2 * h[1:] + h[:-1], h[1:] + 2 * h[:-1]
        same = d[:-1] * d[1:] > 0
        m[1:-1] = np.where(same, (w1 + w2) / (w1 / np.where(same, d[:-1], 1) + w2 / np.where(same, d[1:], 1)), 0.0)
    m[0], m[-1] = d[0], d[-1]
    i = np.clip(np.searchsorted(x, xq) - 1, 0, len(h) - 1)
    t = (xq - x[i]) / h[i]
    h00, h10, h01, h11 = 2 * t ** 3 - 3 * t ** 2 + 1, t ** 3 - 2 * t ** 2 + t, -2 * t ** 3 + 3 * t ** 2, t ** 3 - t ** 2
    return h00 * y[i] + h10 * h[i] * m[i] + h01 * y[i + 1] + h11 * h[i] * m[i + 1]


def sync(local_rot, root_pos, contacts, pos, fps, music_beats, strength=1.0, start_s=0.0):
    """A take (and its world positions, for its motion beats) re-timed onto music_beats (s, take
    time). strength 0..1 scales the warp (0: unchanged). -> (rot, root, contacts, info)."""
    T = local_rot.shape[0]
    duration = (T - 1) / fps
    mo = motion_beats(pos, fps)
    targets, ratio = target_beats(music_beats, mo)
    tau, src = warp_map(mo, targets, duration, start=start_s)
    out_t = np.arange(T) / fps
    w = pchip(tau, src, out_t)
    w = np.where(out_t <= start_s, out_t, w)      # the seed frames keep their own time
    w = out_t + float(np.clip(strength, 0.0, 1.0)) * (w - out_t)
    rot, root, c = retime.at_frames(local_rot, root_pos, w * fps, contacts)
    return rot, root, c, {"beat_ratio": ratio, "beat_anchors": int(len(tau) - 2)}
