"""Musical beats, numpy only: tempo and beat tracking from audio (the dynamic-programming tracker of
Ellis 2007, as librosa.beat.beat_track runs it: median-aggregated onset strength, autocorrelation
tempo with a log-normal prior around 120 BPM, a beat-spacing penalty of tightness 100), beats of a
MIDI file from its tempo map and time signature, and a steady grid at a given tempo for drawn
curves. tests/test_beats.py checks the tracker against librosa.

Times are seconds from the start of the song. Beats(times, tempo, bar, steady, downbeats).
"""
from dataclasses import dataclass, field

import numpy as np

from . import melody
from .errors import MelodyError

HOP = 512                      # melody.onset_strength's default hop, as librosa's
TEMPO_RANGE = (40.0, 240.0)    # a tempo outside is folded by octaves into it
START_BPM = 120.0
TIGHTNESS = 100.0
AC_SIZE_S = 8.0                # autocorrelation window of the tempo estimate
METERS = (3, 4)               # beats per bar the meter estimate chooses between
METER_MIN_BARS = 8            # fewer bars of beats: the meter is not estimated (4/4 is said)
BASS_HZ = 150.0               # mel bands below: the bass and kick that mark a downbeat
STEADY_MIN = 1.3               # the tempo peak over its neighbourhood under which no steady beat is said to
#                                exist (measured: example song 47, click tracks 1.6-1.7, white noise 1.16)


@dataclass
class Beats:
    times: np.ndarray                  # (n,) beat times, s
    tempo: float                       # BPM
    bar: int = 4                       # beats per bar
    steady: bool = True                # False: no steady beat was found (speech, rubato, silence)
    downbeats: np.ndarray = field(default_factory=lambda: np.zeros(0))   # (m,) bar starts, s
    note: str = ""                     # what the animator should know (folded tempo, no steady beat)
    meter_margin: float = 0.0          # estimate_meter's margin (0: the bar was given or assumed)

    def shifted(self, offset_s):
        """The beats from offset_s on, on a clock that starts there (a take starting mid-song)."""
        t, d = np.asarray(self.times, np.float64) - offset_s, np.asarray(self.downbeats, np.float64) - offset_s
        return Beats(t[t >= 0], self.tempo, self.bar, self.steady, d[d >= 0], self.note, self.meter_margin)

    def bar_positions(self):
        """Each beat's place in its bar (0 = downbeat, .. bar-1), or None without downbeats."""
        t = np.asarray(self.times, np.float64)
        if len(self.downbeats) == 0 or len(t) == 0:
            return None
        i0 = int(np.argmin(np.abs(t - self.downbeats[0])))
        return np.mod(np.arange(len(t)) - i0, self.bar)


def as_beats(beats):
    """Beats, or beat times alone (no bar known) -> Beats; None stays None."""
    if beats is None or isinstance(beats, Beats):
        return beats
    t = np.asarray(beats, np.float64).ravel()
    tempo = 60.0 / float(np.median(np.diff(t))) if len(t) > 1 else START_BPM
    return Beats(t, tempo, 4, True, np.zeros(0))


def song_onsets(y, sr):
    """From one spectrogram: the melody line's onset envelope as (envelope, rate), and the beat
    tracker's input as (envelope, rate, mel spectrogram in dB) (the meter reads the spectrogram)."""
    S_db = melody.mel_spectrogram_db(y, sr, hop_length=HOP)
    (mean, median), rate = melody.onset_strength(y, sr, hop_length=HOP, aggregate=("mean", "median"), S_db=S_db)
    return (mean, rate), (median, rate, S_db)


def fold_tempo(bpm, lo=TEMPO_RANGE[0], hi=TEMPO_RANGE[1]):
    """A tempo moved by octaves into [lo, hi] -> (bpm, folded?)."""
    if not np.isfinite(bpm) or bpm <= 0:
        raise MelodyError(f"tempo must be a positive number of beats per minute, got {bpm}")
    b = float(bpm)
    while b > hi:
        b /= 2.0
    while b < lo:
        b *= 2.0
    return b, b != float(bpm)


def _tempogram_mean(env, win):
    """The autocorrelation tempogram of the onset envelope (librosa.feature.tempogram: linear-ramp
    padding, Hann-windowed frames of `win`, each autocorrelation max-normalised), averaged over time."""
    pad = win // 2
    e = np.concatenate([np.linspace(0.0, env[0], pad, endpoint=False), env,
                        np.linspace(env[-1], 0.0, pad + 1)[1:]]) if len(env) else env
    n = len(e) - win + 1
    w = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(win) / win)        # periodic Hann
    n_fft = 1 << int(np.ceil(np.log2(2 * win - 1)))
    acc = np.zeros(win)
    for a in range(0, n, 2048):                                       # frames in chunks: bounded memory
        idx = np.arange(a, min(n, a + 2048))[:, None] + np.arange(win)[None]
        fr = e[idx] * w
        spec = np.fft.rfft(fr, n=n_fft, axis=1)
        ac = np.fft.irfft(spec.real ** 2 + spec.imag ** 2, n=n_fft, axis=1)[:, :win]
        ac /= np.maximum(np.abs(ac).max(axis=1, keepdims=True), 1e-30)
        acc += ac.sum(axis=0)
    return acc / max(n, 1)


def estimate_tempo(env, rate, start_bpm=START_BPM, std_bpm=1.0, max_tempo=320.0):
    """(BPM, prominence) from an onset envelope at `rate` frames/s; prominence: the autocorrelation at
    the beat period over its median within +-30 % of that period."""
    win = int(round(AC_SIZE_S * rate))
    tg = _tempogram_mean(env, win)
    lags = np.arange(win, dtype=np.float64)
    with np.errstate(divide="ignore"):
        bpms = 60.0 * rate / lags
    logprior = -0.5 * ((np.log2(np.where(lags > 0, bpms, 1.0)) - np.log2(start_bpm)) / std_bpm) ** 2
    logprior[bpms >= max_tempo] = -np.inf
    logprior[0] = -np.inf
    score = np.log1p(1e6 * np.maximum(tg, 0.0)) + logprior
    best = int(np.argmax(score))
    # steadiness: how far the autocorrelation at the beat period stands over its neighbourhood
    lo, hi = max(1, int(best * 0.7)), min(win - 1, int(best * 1.3) + 1)
    prominence = float(tg[best] / max(np.median(tg[lo:hi]), 1e-9)) if hi > lo else 0.0
    return float(bpms[best]), prominence


def _track(env, bpm, rate, tightness=TIGHTNESS, trim=True):
    """Ellis's dynamic programme: beat frames (n,) on the onset envelope at the given tempo."""
    fpb = float(np.round(rate * 60.0 / bpm))
    onset = env / (env.std(ddof=1) + 1e-30)
    k = np.arange(-fpb, fpb + 1)
    window = np.exp(-0.5 * (k * 32.0 / fpb) ** 2)
    local = np.convolve(onset, window, mode="same")
    N = len(local)
    cum = np.zeros(N)
    back = np.full(N, -1, dtype=np.int64)
    thresh = 0.01 * local.max()
    first = True
    near, far = int(np.round(fpb / 2)), int(2 * fpb)
    for i in range(N):
        lo, hi = i - far, i - near            # candidate previous beats loc in [i - 2 fpb, i - fpb/2]
        best, loc = -np.inf, -1
        if hi >= 0:
            cand = np.arange(max(lo, 0), hi + 1)
            s = cum[cand] - tightness * (np.log(i - cand) - np.log(fpb)) ** 2
            j = int(np.argmax(s[::-1]))       # ties: the latest, as librosa's descending scan keeps the first max
            best, loc = s[::-1][j], int(cand[::-1][j])
        cum[i] = local[i] + (best if loc >= 0 else 0.0)
        if first and local[i] < thresh:
            back[i] = -1
        else:
            back[i] = loc
            first = False
    # the last beat: the last local maximum of the cumulative score above half their median
    is_max = np.zeros(N, bool)
    if N > 2:
        is_max[1:-1] = (cum[1:-1] > cum[:-2]) & (cum[1:-1] >= cum[2:])
    if N > 1:
        is_max[-1] = cum[-1] > cum[-2]
    if not is_max.any():
        return np.zeros(0, dtype=np.int64)
    med = np.median(cum[is_max])
    cands = np.where(is_max & (cum > 0.5 * med))[0]
    tail = int(cands[-1]) if len(cands) else int(np.argmax(cum))
    beats = []
    n = tail
    while n >= 0:
        beats.append(n)
        n = int(back[n])
    beats = np.array(beats[::-1], dtype=np.int64)
    if trim and len(beats):
        w = np.hanning(5)
        sm = np.convolve(local[beats], w, mode="same")
        th = 0.5 * np.sqrt(np.mean(sm ** 2))
        keep = np.ones(len(beats), bool)
        a = 0
        while a < len(beats) and local[beats[a]] <= th:
            keep[a] = False
            a += 1
        b = len(beats) - 1
        while b >= 0 and local[beats[b]] <= th:
            keep[b] = False
            b -= 1
        beats = beats[keep]
    return beats


def _beat_means(x, frames):
    """Per beat: the mean of x (bands, n) over the frames from that beat to the next -> (beats-1, bands)."""
    c = np.concatenate([np.zeros((x.shape[0], 1)), np.cumsum(x, axis=1, dtype=np.float64)], axis=1)
    a, b = frames[:-1], np.maximum(frames[1:], frames[:-1] + 1)
    return ((c[:, b] - c[:, a]) / (b - a)).T


def estimate_meter(times, env, rate, S_db, sr, meters=METERS):
    """Beats per bar and which beat is the first downbeat, from three cues read at the beats: the
    spectrum repeats with the bar (cosine similarity of beat-mean mel spectra at a lag of one and two
    bars), so does the accent (autocorrelation of the onset strength at the beats), and the bass
    (mel bands under BASS_HZ, the first 0.1 s of each beat) is strongest on the downbeat.
    benchmarks/beats.py measures it on the Tang songs (waltz 3/4, the others 4/4).
    -> (bar, phase (index of the first downbeat in times), margin (the winner's score over the
    runner-up's)); (4, 0, 0.0) with fewer than METER_MIN_BARS bars of beats."""
    fr = np.round(np.asarray(times) * rate).astype(np.int64)
    fr = fr[(fr >= 0) & (fr < S_db.shape[1])]
    if len(fr) < METER_MIN_BARS * max(meters) + 1:
        return 4, 0, 0.0
    F = _beat_means(S_db, fr)
    F -= F.mean(0)
    F /= np.linalg.norm(F, axis=1, keepdims=True) + 1e-9
    acc = env[np.minimum(len(env) - 1, fr[:-1])]
    acc = acc - acc.mean()
    low = S_db[melody.mel_centres_hz(sr, S_db.shape[0]) < BASS_HZ].mean(0)
    span = max(1, int(round(0.1 * rate)))
    bass = np.array([low[f:f + span].max() for f in fr[:-1]])
    bass = (bass - bass.mean()) / (bass.std() + 1e-9)

    def spec(lag):
        return float(np.mean(np.sum(F[lag:] * F[:-lag], 1)))

    def accent(lag):
        return float(np.mean(acc[lag:] * acc[:-lag]) / (acc.var() + 1e-12))

    scores, phases = {}, {}
    for L in meters:
        on = [float(np.mean(bass[p::L])) for p in range(L)]
        phases[L] = int(np.argmax(on))
        scores[L] = (spec(L) + spec(2 * L)) / 2 + (accent(L) + accent(2 * L)) / 2 + max(on)
    ranked = sorted(meters, key=lambda L: -scores[L])
    return ranked[0], phases[ranked[0]], float(scores[ranked[0]] - scores[ranked[1]])


def beat_track(y, sr, bar=None, onset=None):
    """Audio samples -> Beats. A song with no steady beat (speech, silence, rubato) still gets a
    grid at the estimated tempo, with steady=False and a note saying so. bar: beats per bar, or
    None to estimate it and the downbeats (estimate_meter). onset: (envelope, rate, mel
    spectrogram dB) from song_onsets when the caller has it already."""
    y = np.asarray(y, np.float32).ravel()
    if y.size == 0:
        raise MelodyError("audio has no samples")
    if onset is None:
        onset = song_onsets(y, sr)[1]
    env, rate, S_db = onset
    estimate = bar is None
    bar = 4 if estimate else int(bar)
    duration = len(y) / float(sr)
    if env.max() <= 0 or len(env) < int(2 * rate):
        bpm = START_BPM
        return Beats(np.arange(0.0, duration, 60.0 / bpm), bpm, bar, False, np.arange(0.0, duration, bar * 60.0 / bpm),
                     "no steady beat found (silent or too short); a 120 BPM grid is used")
    raw, prominence = estimate_tempo(env, rate)
    bpm, folded = fold_tempo(raw)
    frames = _track(env, bpm, rate)
    times = frames * HOP / float(sr)
    steady = prominence >= STEADY_MIN and len(times) >= 4
    note = ""
    if folded:
        note = f"tempo {raw:.0f} BPM folded to {bpm:.0f} BPM (outside {TEMPO_RANGE[0]:.0f}-{TEMPO_RANGE[1]:.0f})"
    if not steady:
        note = (note + "; " if note else "") + "no steady beat found; the beats are a guess"
        if len(times) < 4:
            times = np.arange(0.0, duration, 60.0 / bpm)
    phase, margin = 0, 0.0
    if estimate and steady:
        bar, phase, margin = estimate_meter(times, env, rate, S_db, sr)
    return Beats(times, bpm, bar, steady, times[phase::bar].copy(), note, margin)


def grid(tempo_bpm, seconds, bar=4, offset_s=0.0):
    """A steady beat grid (for drawn curves): Beats at tempo over [0, seconds)."""
    bpm, folded = fold_tempo(tempo_bpm)
    t = np.arange(offset_s, seconds, 60.0 / bpm)
    return Beats(t, bpm, bar, True, t[::bar].copy(), f"tempo folded to {bpm:.0f} BPM" if folded else "")
