"""Beat sync: motion beats (the local minima of the joint speed, as Bailando's beat-alignment
score reads them) on the music's beats, in the style's count.

After sampling, a take is re-timed (sync): a time warp that moves its motion beats onto the
nearest steps, within a bounded local tempo change (poses by cubics through the neighbouring
frames, core.retime; synth locks the feet after it). The warp shifts the dance against its
control and scales its speed by the local tempo change, which costs melody r, so a melody-driven
take is moved at most NUDGE_REACH of the step spacing and NUDGE_REACH_S; a random take, with no
melody to keep, by up to half a step (benchmarks/beats.py measures both). The take is not steered
while it is sampled: asking the control for a slow moment on each step landed more steps but cost
realism (12 seeds: FID_k x1.30 rumba, x1.41 waltz against x0.98 / x0.93 for the warp alone;
docs/experiments.md).

The training dances are only weakly locked to their music's beats (DESIGN.md), so the model does
not step on the beat by itself. Where the steps land: the style's own count (STEP_PATTERNS) when
the song is in the style's meter and its downbeats are known, else every beat; or every other
beat (from the downbeat), one per bar in 3/4, or every half beat, whichever is nearest the take's
own step rate.
"""
import numpy as np

from . import melody, retime
from .beats import as_beats

MAX_STRETCH = 1.25        # local tempo change at most 25 % faster or slower
NUDGE_REACH = 0.3         # a melody-driven take's motion beat moves at most this share of the step spacing ...
NUDGE_REACH_S = 0.18      # ... and at most this far (s)
BEAT_SMOOTH_S = 5.0 / 60.0   # Bailando smooths the joint speed with sigma = 5 frames at 60 fps
# style: (beats per bar, where in the bar a step lands (beats from the downbeat), the count's name)
STEP_PATTERNS = {
    "waltz": (3, (0, 1, 2), "waltz 1-2-3"),
    "chacha": (4, (1, 2, 3, 3.5, 0), "cha-cha 2-3-4-and-1"),
    "rumba": (4, (1, 2, 3), "rumba 2-3-4(-1)"),        # the step on 4 is held through 1
    "salsa": (4, (0, 1, 2), "salsa 1-2-3, 5-6-7"),      # on 1: no step on 4 and 8
}


def motion_beats(pos, fps, first_frame=0):
    """Motion beat times (s) of world positions (T, J, 3): local minima of the mean joint speed,
    Gaussian-smoothed (Bailando). first_frame: pos[0]'s frame on the clock the times are on."""
    v = np.linalg.norm(np.diff(pos, axis=0), axis=-1).mean(-1)
    v = melody.gaussian_smooth(v, BEAT_SMOOTH_S * fps)
    k = np.where((v[1:-1] < v[:-2]) & (v[1:-1] < v[2:]))[0] + 1
    return (k + 1 + first_frame) / fps


def phase_channels(beat_times, n_frames, fps):
    """(n_frames, 2) beat phase [sin, cos](2 pi phi), phi the fraction of the way from one beat to the
    next at each frame (extrapolated by the first and last intervals beyond them); zeros (the
    channel off) with fewer than two beats. The model's beat-phase control input: training reads it
    from the dance's own motion beats, synthesis from the music's beats in the style's count."""
    b = np.unique(np.asarray(beat_times, np.float64))
    out = np.zeros((n_frames, 2), np.float32)
    if len(b) < 2 or n_frames == 0:
        return out
    t = np.arange(n_frames) / fps
    i = np.clip(np.searchsorted(b, t, side="right") - 1, 0, len(b) - 2)
    phi = (t - b[i]) / (b[i + 1] - b[i])       # < 0 before the first beat, > 1 after the last
    out[:, 0], out[:, 1] = np.sin(2 * np.pi * phi), np.cos(2 * np.pi * phi)
    return out


def _in_bar(beats, places):
    """Times of the given places in each bar (beats from the downbeat; fractions between beats)."""
    t, pos = np.asarray(beats.times, np.float64), beats.bar_positions()
    out = []
    for p in places:
        whole, frac = int(np.floor(p)), p - np.floor(p)
        i = np.where(pos == whole)[0]
        i = i[i + (frac > 0) < len(t)]
        out.append(t[i] + frac * (t[np.minimum(i + 1, len(t) - 1)] - t[i]))
    return np.unique(np.concatenate(out)) if out else np.zeros(0)


def target_beats(music_beats, motion_b, style=None, step_s=None):
    """The music times the motion should step on, chosen by the take's own step rate (motion beats
    per second; or one per step_s seconds, the style's typical step, before there is a take) among:
    the style's count or every beat, every other beat or one per bar, every half beat.
    music_beats: core.beats.Beats or beat times. -> (times, name)."""
    b = as_beats(music_beats)
    mb = np.asarray(b.times, np.float64)
    if len(mb) < 2 or (step_s is None and len(motion_b) < 2):
        return mb, "every beat"
    known = b.bar_positions() is not None
    pattern = STEP_PATTERNS.get(style)
    if known and pattern is not None and pattern[0] == b.bar:
        main = (_in_bar(b, pattern[1]), pattern[2])
    else:
        main = (mb, "every beat")
    if known and b.bar == 3:
        coarse = (_in_bar(b, (0,)), "one per bar")
    elif known:
        coarse = (_in_bar(b, (0, 2)), "every other beat")
    else:
        coarse = (mb[::2], "every other beat")
    fine = (np.sort(np.concatenate([mb, (mb[:-1] + mb[1:]) / 2])), "half beats")
    span = max(mb[-1] - mb[0], 1e-9)
    own = 1.0 / (float(step_s) if step_s is not None else float(np.median(np.diff(motion_b))))
    best = min((c for c in (main, coarse, fine) if len(c[0]) >= 2),
               key=lambda c: abs(np.log(own * span / len(c[0]))))
    return best


def warp_map(motion_b, music_b, duration, start=0.0, max_stretch=None, reach=None):
    """Anchors (out times, motion times), both increasing, from (0, 0) to (duration, duration): each
    target beat after `start` takes the nearest unused motion beat within `reach` s (default: half
    the targets' spacing), dropped when the local stretch would exceed max_stretch."""
    max_stretch = MAX_STRETCH if max_stretch is None else max_stretch
    tau, src = [0.0, start], [0.0, start]
    if start <= 0:
        tau, src = [0.0], [0.0]
    mo = np.asarray(motion_b, np.float64)
    mb = np.asarray(music_b, np.float64)
    half = 0.5 * float(np.median(np.diff(mb))) if len(mb) > 1 else 0.25
    reach = half if reach is None else min(float(reach), half)
    used = -np.inf
    for b in mb:
        if b <= start + 0.2 or b >= duration - 0.2:
            continue
        c = mo[(mo > used) & (np.abs(mo - b) < reach)]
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


def sync(local_rot, root_pos, contacts, pos, fps, music_beats, strength=1.0, start_s=0.0, style=None,
         steps=None):
    """A take (and its world positions, for its motion beats) re-timed onto music_beats
    (core.beats.Beats or beat times, s of take time) in the style's count (target_beats), or onto
    steps = (times, name), a melody-driven take's steps chosen before it was sampled, moving its
    motion beats at most NUDGE_REACH of their spacing and NUDGE_REACH_S. strength 0..1 scales the warp
    (0: unchanged). -> (rot, root, contacts, info)."""
    T = local_rot.shape[0]
    duration = (T - 1) / fps
    mo = motion_beats(pos, fps)
    reach = None
    if steps is not None:
        targets, pattern = steps
        spacing = float(np.median(np.diff(targets))) if len(targets) > 1 else 0.5
        reach = min(NUDGE_REACH * spacing, NUDGE_REACH_S)
    else:
        targets, pattern = target_beats(music_beats, mo, style)
    tau, src = warp_map(mo, targets, duration, start=start_s, reach=reach)
    out_t = np.arange(T) / fps
    w = pchip(tau, src, out_t)
    w = np.where(out_t <= start_s, out_t, w)      # the seed frames keep their own time
    w = out_t + float(np.clip(strength, 0.0, 1.0)) * (w - out_t)
    rot, root, c = retime.at_frames(local_rot, root_pos, w * fps, contacts)
    return rot, root, c, {"beat_pattern": pattern, "beat_anchors": int(len(tau) - 2)}
