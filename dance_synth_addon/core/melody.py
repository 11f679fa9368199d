"""Melody lines: the dance melody line of a motion, the control signal built from it, the music
melody line (numpy onset strength matching librosa.onset.onset_strength), the MIDI melody line,
and the mapping of any curve onto a style's melody range.

All melody lines here are 1-D arrays at the model frame rate (one value per frame).
"""
import numpy as np

from .errors import MelodyError
from .skeleton import fk, MELODY_JOINTS

DANCE_SIGMA_S = 0.15   # Gaussian smoothing of the dance melody line, seconds
MUSIC_SIGMA_S = 0.25   # onset envelopes are spikier than joint speeds
CONTROL_POINTS = 12    # paper: 12 points over the next second


def running_max(x, half):
    """Running maximum of x (T,) over +-half samples (edges: nearest)."""
    from numpy.lib.stride_tricks import sliding_window_view
    x = np.asarray(x)
    pad = np.concatenate([np.repeat(x[:1], half), x, np.repeat(x[-1:], half)])
    return sliding_window_view(pad, 2 * half + 1).max(axis=-1)


def gaussian_kernel(sigma):
    """The sampled, normalised Gaussian of gaussian_smooth: taps at -r..r, r = ceil(4 sigma)."""
    r = int(np.ceil(4.0 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    return k / k.sum()


def gaussian_smooth(x, sigma):
    """Gaussian filter along axis 0 with edge ('nearest') padding; sigma in samples."""
    x = np.asarray(x, dtype=np.float64)
    if sigma <= 0 or x.shape[0] == 0:
        return x.copy()
    k = gaussian_kernel(sigma)
    r = len(k) // 2
    pad = np.concatenate([np.repeat(x[:1], r, 0), x, np.repeat(x[-1:], r, 0)], axis=0)
    if x.ndim == 1:
        return np.convolve(pad, k, mode="valid")
    return np.stack([np.convolve(pad[:, i], k, mode="valid") for i in range(x.shape[1])], axis=1)


def dance_melody_line(world_pos, fps, joint_index):
    """Sum of key-joint speeds (m/s), Gaussian-smoothed. world_pos (T, J, 3), joint_index: list of J ids."""
    p = world_pos[:, joint_index]
    v = np.zeros(p.shape[:2])
    if p.shape[0] > 1:
        v[1:] = np.linalg.norm(np.diff(p, axis=0), axis=-1) * fps
        v[0] = v[1]
    return gaussian_smooth(v.sum(axis=1), DANCE_SIGMA_S * fps)


def motion_melody_line(skel, local_rot, root_pos, fps):
    pos, _ = fk(skel, local_rot, root_pos)
    return dance_melody_line(pos, fps, skel.idx(MELODY_JOINTS))


def control_signal(line, fps, points=CONTROL_POINTS):
    """(T,) melody line -> (T, points) control: L(t + k*dt) - L(t), k = 1..points, dt = 1 s / points.

    Beyond the end the line holds its last value.
    """
    line = np.asarray(line, dtype=np.float64)
    T = line.shape[0]
    t = np.arange(T, dtype=np.float64)
    offs = np.arange(1, points + 1) * (fps / points)
    q = np.clip(t[:, None] + offs[None, :], 0, T - 1)
    fut = np.interp(q.ravel(), t, line).reshape(T, points)
    return fut - line[:, None]


def check_curve(values, what="melody curve"):
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        raise MelodyError(f"{what} is empty")
    if not np.all(np.isfinite(v)):
        raise MelodyError(f"{what} contains NaN or infinite values")
    if np.abs(v).max() > MAX_ABS_VALUE:     # its range is mapped onto the style's: no overflow there
        raise MelodyError(f"{what} has values beyond +-{MAX_ABS_VALUE:g}")
    return v


MAX_ABS_VALUE = 1e12


def fit_to_style(curve, stats):
    """Map a relative curve onto a style's melody range (stats: dict with p05, p95, mean).

    The curve's own 5th..95th percentile range maps onto the style's; a flat curve (or silence)
    maps onto the style's mean, which still gives a dance.
    """
    c = check_curve(curve)
    lo, hi = np.percentile(c, [5.0, 95.0])
    if hi - lo < 1e-9:
        return np.full_like(c, float(stats["mean"]))
    out = (c - lo) / (hi - lo) * (stats["p95"] - stats["p05"]) + stats["p05"]
    return np.maximum(out, 0.0)  # a speed sum is never negative


QUANTILE_LEVELS = (1.0,) + tuple(float(q) for q in range(5, 100, 5)) + (99.0,)   # percent; the weights store these


def match_to_style(curve, stats):
    """Map a music melody line onto a style by distribution (quantile matching): each frame takes
    the style's dance melody value at the frame's rank in the curve (ties share their mean rank).

    Onset strength is in arbitrary units and unevenly spread, so its linear map (fit_to_style)
    leaves most frames in a narrow band (the example song in waltz: a plateau near the style's 95th
    percentile with small ripples); this keeps the music's order of louder and quieter moments and
    gives the request the distribution of the style's own melody lines (stats["quantiles"], at
    QUANTILE_LEVELS, from the training data). Ranks beyond the
    1st..99th percentile hold those ends. A flat curve (silence) maps onto the style's mean; stats
    without quantiles (older weights files) fall back to fit_to_style.
    """
    c = check_curve(curve)
    q = stats.get("quantiles")
    if q is None:
        return fit_to_style(c, stats)
    if np.ptp(c) < 1e-9:
        return np.full_like(c, float(stats["mean"]))
    return np.interp(100.0 * rank_curve(c), QUANTILE_LEVELS, np.asarray(q, dtype=np.float64))


def rank_curve(curve):
    """Each frame's rank in the curve, 0 (lowest) .. 1 (highest); equal values share their mean rank.
    What the Graph Editor shows of a music line: match_to_style asks for the style's melody value
    at this rank, so the curve on screen is the request up to the style's own scale."""
    c = check_curve(curve)
    if len(c) < 2 or np.ptp(c) < 1e-9:
        return np.full_like(c, 0.5)
    _, inverse = np.unique(c, return_inverse=True)
    first = np.concatenate([[0], np.cumsum(np.bincount(inverse))])      # rank of each value's first frame
    return ((first[:-1] + first[1:] - 1) / 2.0)[inverse] / (len(c) - 1)


def hold_to(line, n):
    """A line (T,) cut to n frames, or held at its last value up to n (an empty line: zeros)."""
    line = np.asarray(line, np.float64)
    if len(line) >= n:
        return line[:n]
    return np.concatenate([line, np.full(n - len(line), line[-1] if len(line) else 0.0)])


def mirror_to(line, n):
    """A line (T,) cut to n frames, or run on by playing it back and forth (its last frame, then
    backwards to its first, then forwards again) up to n: continuous, and every stretch of it is
    the line's own shape, where holding the last value asks for one level for the rest (a 16 s
    held-out salsa line ending low held a 30 s take still for 14 s). An empty line: zeros."""
    line = np.asarray(line, np.float64)
    if len(line) >= n or len(line) < 2:
        return hold_to(line, n)
    period = np.concatenate([line, line[-2:0:-1]])      # forwards, then back, without repeating the ends
    return np.resize(period, n)


def resample_curve(times, values, fps, n_frames):
    """Sample a curve given at `times` (s) at the model rate; holds the ends."""
    times = check_curve(times, "curve times")
    values = check_curve(values)
    if times.shape != values.shape:
        raise MelodyError("curve times and values differ in length")
    order = np.argsort(times, kind="stable")
    t = np.arange(n_frames) / fps
    return np.interp(t, times[order], values[order])


# ---- music melody line: onset strength as librosa computes it -------------------------------

def _hz_to_mel(f):
    f = np.asarray(f, dtype=np.float64)
    f_sp = 200.0 / 3
    mels = f / f_sp
    min_log_hz, min_log_mel, logstep = 1000.0, 1000.0 / f_sp, np.log(6.4) / 27.0
    return np.where(f >= min_log_hz, min_log_mel + np.log(np.maximum(f, 1e-10) / min_log_hz) / logstep, mels)


def _mel_to_hz(m):
    m = np.asarray(m, dtype=np.float64)
    f_sp = 200.0 / 3
    min_log_hz, min_log_mel, logstep = 1000.0, 1000.0 / f_sp, np.log(6.4) / 27.0
    return np.where(m >= min_log_mel, min_log_hz * np.exp(logstep * (m - min_log_mel)), f_sp * m)


def mel_filterbank(sr, n_fft, n_mels=128, fmin=0.0, fmax=None):
    """Slaney-style mel filters with Slaney area normalisation (librosa.filters.mel defaults)."""
    fmax = sr / 2.0 if fmax is None else fmax
    fft_f = np.linspace(0, sr / 2.0, 1 + n_fft // 2)
    mel_f = _mel_to_hz(np.linspace(_hz_to_mel(fmin), _hz_to_mel(fmax), n_mels + 2))
    fdiff = np.diff(mel_f)
    ramps = mel_f[:, None] - fft_f[None, :]
    lower = -ramps[:-2] / fdiff[:-1, None]
    upper = ramps[2:] / fdiff[1:, None]
    w = np.maximum(0.0, np.minimum(lower, upper))
    w *= (2.0 / (mel_f[2:n_mels + 2] - mel_f[:n_mels]))[:, None]
    return w


def mel_spectrogram_db(y, sr, n_fft=2048, hop_length=512, n_mels=128, chunk_frames=2048):
    """Power mel spectrogram in dB, top_db=80 (librosa.power_to_db(melspectrogram(y=y, sr=sr)) with its
    defaults: centred STFT with zero padding, periodic Hann window, Slaney mel filters), computed in
    chunks so a 20-minute song needs no frame matrix of its own. -> (n_mels, n_frames) float32."""
    y = np.asarray(y, dtype=np.float32).ravel()
    if y.size == 0:
        raise MelodyError("audio has no samples")
    pad = n_fft // 2
    n_padded = y.size + 2 * pad          # the centred signal, zero-padded per chunk (no padded copy of y)
    n_frames = 1 + (n_padded - n_fft) // hop_length if n_padded >= n_fft else 0
    S_db = np.zeros((n_mels, n_frames), dtype=np.float32)
    if n_frames < 2:
        return S_db
    n = np.arange(n_fft)
    window = (0.5 - 0.5 * np.cos(2.0 * np.pi * n / n_fft)).astype(np.float32)  # periodic Hann
    mel = mel_filterbank(sr, n_fft, n_mels).astype(np.float32)
    for a in range(0, n_frames, chunk_frames):
        b = min(n_frames, a + chunk_frames)
        lo = a * hop_length - pad                     # the chunk's span in y's own indices
        hi = (b - 1) * hop_length - pad + n_fft
        seg = np.zeros(hi - lo, np.float32)
        seg[max(0, -lo):min(hi, y.size) - lo] = y[max(0, lo):min(hi, y.size)]
        idx = (np.arange(b - a) * hop_length)[:, None] + n[None, :]
        frames = seg[idx] * window
        spec = np.fft.rfft(frames, n=n_fft, axis=1)
        power = (spec.real ** 2 + spec.imag ** 2).astype(np.float32)
        S_db[:, a:b] = 10.0 * np.log10(np.maximum(1e-10, mel @ power.T))
    return np.maximum(S_db, S_db.max() - 80.0)


def mel_centres_hz(sr, n_mels=128):
    """Centre frequency (Hz) of each of mel_filterbank's bands."""
    return _mel_to_hz(np.linspace(_hz_to_mel(0.0), _hz_to_mel(sr / 2.0), n_mels + 2))[1:-1]


def onset_strength(y, sr, n_fft=2048, hop_length=512, n_mels=128, chunk_frames=2048, aggregate="mean",
                   S_db=None):
    """Onset strength envelope, equal to librosa.onset.onset_strength(y=y, sr=sr) (its defaults:
    spectral flux of mel_spectrogram_db, lag 1, mean over bands; aggregate="median" as
    librosa.beat.beat_track asks for).
    Returns (envelope (n_frames,), frame rate in Hz); with aggregate a tuple of those names, a tuple
    of envelopes from the one spectrogram (the melody line and the beat tracker read one each).
    S_db: mel_spectrogram_db(y, sr, ...) when the caller has it already.
    """
    many = isinstance(aggregate, tuple)
    names = aggregate if many else (aggregate,)
    if S_db is None:
        S_db = mel_spectrogram_db(y, sr, n_fft, hop_length, n_mels, chunk_frames)
    n_frames = S_db.shape[1]
    if n_frames < 2:
        zeros = tuple(np.zeros(max(n_frames, 1)) for _ in names)
        return (zeros if many else zeros[0]), sr / hop_length
    flux = np.maximum(0.0, S_db[:, 1:] - S_db[:, :-1])
    lead = 1 + n_fft // (2 * hop_length)
    envs = tuple(np.concatenate([np.zeros(lead), np.median(flux, axis=0) if name == "median" else flux.mean(axis=0)])
                 [:n_frames].astype(np.float64) for name in names)
    return (envs if many else envs[0]), sr / hop_length


def music_melody_line(y, sr, fps, n_frames=None, onset=None):
    """Audio samples -> music melody line at the model rate (onset strength, Gaussian-smoothed).
    onset: (envelope, rate) of onset_strength(y, sr) when the caller has it already.

    Units are the onset envelope's; fit_to_style maps it onto a style's dance melody range.
    """
    env, rate = onset if onset is not None else onset_strength(y, sr)
    env = gaussian_smooth(env, MUSIC_SIGMA_S * rate)
    duration = len(y) / float(sr)
    if n_frames is None:
        n_frames = max(1, int(round(duration * fps)))
    t_env = np.arange(len(env)) / rate
    return np.interp(np.arange(n_frames) / fps, t_env, env)


def notes_melody_line(onsets_s, velocities, fps, n_frames=None):
    """MIDI melody line: velocity-weighted note onsets, as an impulse train, Gaussian-smoothed."""
    onsets_s = np.asarray(onsets_s, dtype=np.float64)
    velocities = np.asarray(velocities, dtype=np.float64)
    if onsets_s.size == 0:
        raise MelodyError("MIDI file has no notes")
    if n_frames is None:
        n_frames = int(np.ceil(onsets_s.max() * fps)) + int(fps)
    imp = np.zeros(n_frames)
    idx = np.clip(np.round(onsets_s * fps).astype(np.int64), 0, n_frames - 1)
    np.add.at(imp, idx, velocities / 127.0)
    return gaussian_smooth(imp, MUSIC_SIGMA_S * fps)


MAX_CSV_ROWS = 1_000_000
MAX_CURVE_SECONDS = 3 * 3600   # as audio.MAX_SECONDS: the longest song a curve can stand for


def read_melody_csv(path):
    """`time_seconds,value` rows (a header line is allowed) -> (times, values)."""
    import csv
    times, values = [], []
    try:
        with open(path, newline="", encoding="utf-8", errors="replace") as f:
            for i, row in enumerate(csv.reader(f), start=1):
                if not row or (len(row) == 1 and not row[0].strip()):
                    continue
                if i > MAX_CSV_ROWS:
                    raise MelodyError(f"{path}: more than {MAX_CSV_ROWS} rows")
                if len(row) < 2:
                    raise MelodyError(f"{path}, line {i}: expected 'time_seconds,value'")
                try:
                    t, v = float(row[0]), float(row[1])
                except ValueError:
                    if i == 1:
                        continue  # header
                    raise MelodyError(f"{path}, line {i}: not numbers: {','.join(row)[:40]!r}") from None
                times.append(t)
                values.append(v)
    except OSError as e:
        raise MelodyError(f"{path}: cannot read ({e.strerror})") from None
    except csv.Error as e:
        raise MelodyError(f"{path}: malformed CSV ({e})") from None
    if not times:
        raise MelodyError(f"{path}: no rows")
    t = np.asarray(times, dtype=np.float64)
    if np.all(np.isfinite(t)) and t.max() > MAX_CURVE_SECONDS:
        raise MelodyError(f"{path}: a time of {t.max():.4g} s; melody curves may span up to "
                          f"{MAX_CURVE_SECONDS // 3600} hours")
    t = check_curve(t, f"{path}: times")
    v = check_curve(values, f"{path}: values")
    if np.any(t < 0):
        raise MelodyError(f"{path}: negative times")
    return t, v


PRESETS = ("FLAT", "RAMP_UP", "RAMP_DOWN", "PULSES", "RANDOM_WALK")


def preset_curve(kind, n_frames, fps, tempo_bpm=120.0, seed=0):
    """Relative melody curves in 0..1 for the panel's presets, n_frames long at fps."""
    if n_frames < 1:
        raise MelodyError("a melody preset needs at least one frame")
    t = np.arange(n_frames) / fps
    if kind == "FLAT":
        return np.full(n_frames, 0.5)
    if kind == "RAMP_UP":
        return np.linspace(0.0, 1.0, n_frames)
    if kind == "RAMP_DOWN":
        return np.linspace(1.0, 0.0, n_frames)
    if kind == "PULSES":
        if not 20 <= tempo_bpm <= 300:
            raise MelodyError(f"tempo must be 20..300 BPM, got {tempo_bpm}")
        # one pulse per bar of 4 beats: an energetic peak easing back
        phase = (t * tempo_bpm / 60.0 / 4.0) % 1.0
        return np.exp(-((phase - 0.25) ** 2) / 0.02)
    if kind == "RANDOM_WALK":
        rng = np.random.default_rng(seed)
        w = np.cumsum(rng.normal(0, 1, n_frames)) / np.sqrt(fps)
        w = gaussian_smooth(w, 0.5 * fps)
        lo, hi = w.min(), w.max()
        return (w - lo) / (hi - lo) if hi > lo else np.full(n_frames, 0.5)
    raise MelodyError(f"unknown preset {kind!r}; one of {', '.join(PRESETS)}")


