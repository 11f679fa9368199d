"""generate(): the one entry the operators, the CLI and the tests call to make dance.

Random dance (melody=None) and melody-controlled dance (a music, MIDI or drawn melody line) are
one model with the control switched on or off. Output: one Motion per take.
"""
import math
import os
from dataclasses import dataclass, field, replace

import numpy as np

from . import blas, features, footlock, melody as melody_mod, weights as wmod
from .errors import Cancelled, InputError, WeightsError
from .skeleton import Skeleton
from .tclstm import TCLSTM

MAX_TAKES = 16
MAX_SECONDS = 30 * 60          # 30 minutes; memory is O(frames x features) per take, model state O(1)
COND_CHUNK = 64                # frames of control-conv terms computed at once (640 KB: stays in L2)


@dataclass
class Motion:
    """One take. local_rot (T, J, 4) quaternions (w, x, y, z), root_pos (T, 3) metres (Y-up,
    core's frame), contacts (T, 2) 0/1, produced dance melody line (T,) in m/s."""
    skeleton: Skeleton
    local_rot: np.ndarray
    root_pos: np.ndarray
    contacts: np.ndarray
    fps: float
    style: str
    seed: int
    take: int
    melody: np.ndarray
    requested: np.ndarray = None
    info: dict = field(default_factory=dict)

    @property
    def frames(self):
        return self.local_rot.shape[0]

    @property
    def name(self):
        return f"{self.style}_s{self.seed}_t{self.take + 1}"


class Model:
    """The loaded weights: numpy network, skeleton, normalisation, styles, seeds, melody stats."""

    def __init__(self, path=None, loaded=None):
        """From a weights file, or from `loaded` = (tensors, meta) already in memory (the fine-tuner's
        current weights); either way through the same validation."""
        self.path = os.fspath(path or wmod.DEFAULT_PATH) if loaded is None else "<memory>"
        if loaded is None:
            tensors, meta = wmod.load(self.path)
        else:
            tensors, meta = loaded
            wmod.validate(tensors, meta, self.path)
        self.meta = meta
        self.cfg = meta["config"]
        self.net = TCLSTM(tensors, self.cfg)
        self.skel = Skeleton.from_dict(meta["skeleton"])
        self.fps = float(meta["fps"])
        self.styles = list(meta["styles"])
        self.mean = np.asarray(meta["norm_mean"], np.float32)
        self.std = np.asarray(meta["norm_std"], np.float32)
        self.control_scale = float(meta["control_scale"])
        self.melody_stats = meta["melody_stats"]
        self.seed_frames = int(self.cfg["seed_frames"])
        self.seeds = tensors.get("seeds")
        self.seed_styles = tensors.get("seed_styles")
        self.D = self.net.D

    def style_index(self, style):
        if style not in self.styles:
            raise InputError(f"unknown style {style!r}; valid styles: {', '.join(self.styles)}")
        return self.styles.index(style)

    def seed_clips(self, style):
        si = self.style_index(style)
        if self.seeds is None:
            return None
        clips = self.seeds[self.seed_styles == si]
        return clips if len(clips) else None


_MODELS = {}


def load_model(path=None):
    """Cached Model per path (the add-on loads the bundled weights once)."""
    key = os.path.abspath(os.fspath(path or wmod.DEFAULT_PATH))
    m = _MODELS.get(key)
    if m is None or m._mtime != os.path.getmtime(key):
        m = Model(key)
        m._mtime = os.path.getmtime(key)
        _MODELS[key] = m
    return m


def seed_from_motion(model, local_rot, root_pos):
    """The user's own animation (on the dance skeleton, >= seed frames) -> seed feature frames."""
    n = model.seed_frames
    if local_rot.shape[0] < n:
        raise InputError(f"a seed motion needs at least {n} frames, got {local_rot.shape[0]}")
    x = features.encode(model.skel, local_rot[-n - 1:], root_pos[-n - 1:], model.fps)
    return x[-n:]


def _check_params(model, style, seconds, takes, temperature):
    model.style_index(style)
    try:
        seconds = float(seconds)
    except (TypeError, ValueError):
        raise InputError(f"seconds must be a number, got {seconds!r}") from None
    if not np.isfinite(seconds) or seconds <= 0:
        raise InputError(f"seconds must be positive, got {seconds}")
    if seconds > MAX_SECONDS:
        raise InputError(f"at most {MAX_SECONDS} s ({MAX_SECONDS // 60} minutes) per generation, got {seconds:g} s; "
                         "generate in parts with Continue")
    min_s = (model.seed_frames + 1) / model.fps
    if seconds < min_s:
        raise InputError(f"seconds must be at least {min_s:.2f} (the {model.seed_frames} seed frames + 1)")
    if not isinstance(takes, (int, np.integer)) or not 1 <= takes <= MAX_TAKES:
        raise InputError(f"takes must be an integer from 1 to {MAX_TAKES} to a generation, got {takes!r}")
    if not np.isfinite(temperature) or not 0.0 <= temperature <= 3.0:
        raise InputError(f"temperature must be between 0 and 3, got {temperature}")
    return seconds


MELODY_SOURCES = ("curve", "music")


def requested_line(model, style, melody, n_frames, source="curve"):
    """A relative melody curve at the model rate -> the requested dance melody line (style units).

    source "curve" (drawn, preset, CSV): the curve's 5th..95th percentile range maps linearly onto
    the style's (melody.fit_to_style), so the drawn shape is what is asked for. "music" (audio or
    MIDI melody lines, whose units are arbitrary): mapped by distribution (melody.match_to_style).
    """
    if source not in MELODY_SOURCES:
        raise InputError(f"melody source must be one of {', '.join(MELODY_SOURCES)}, got {source!r}")
    v = melody_mod.check_curve(melody)
    if len(v) != n_frames:  # stretch/hold so the curve covers the dance
        if len(v) > n_frames:
            v = v[:n_frames]
        else:
            v = np.concatenate([v, np.full(n_frames - len(v), v[-1])])
    fit = melody_mod.match_to_style if source == "music" else melody_mod.fit_to_style
    return fit(v, model.melody_stats[style])


NOISE_CORRELATION = 0.9   # pole of the sampling-noise filter (see SmoothNoise)
NOISE_ORDER = 2           # 1: AR(1) noise; 2: two AR(1) stages in cascade (smoother second differences)
WHITE_CHUNK = 32          # frames of noise drawn and filtered at once (the filter costs ~N^2 per chunk)


class SmoothNoise:
    """Standard-normal draws per frame and take that vary smoothly over time.

    Order 1 is an AR(1) process e_t = rho e_{t-1} + sqrt(1 - rho^2) w_t. Order 2 filters white
    noise through two such poles in cascade, s1 = rho s1 + w, s2 = rho s2 + s1, scaled by
    sqrt((1 - rho^2)^3 / (1 + rho^2)) (the stationary variance of the double pole is
    (1 + rho^2) / (1 - rho^2)^3): still N(0, 1) per frame, but its frame-to-frame acceleration is
    far smaller, which is what makes joints jitter. Starts stationary after a burn-in.

    The filter runs WHITE_CHUNK frames at a time, in float64, as products with the filter's impulse
    responses over the chunk (_chunk_filters): two numpy calls per chunk instead of five per frame.
    """

    def __init__(self, rngs, dim, rho, order):
        if not 0.0 <= rho < 1.0:
            raise InputError(f"noise_correlation must be in [0, 1), got {rho}")
        if order not in (1, 2):
            raise InputError(f"noise order must be 1 or 2, got {order}")
        self.rngs, self.dim, self.rho, self.order = rngs, dim, float(rho), order
        self.b = np.sqrt(1.0 - rho ** 2)
        self.scale = np.sqrt((1.0 - rho ** 2) ** 3 / (1.0 + rho ** 2)) if order == 2 else 1.0
        self.A, self.a = _chunk_filters(self.rho, order, WHITE_CHUNK)
        K = len(rngs)
        # the filter's state after the last frame handed out: s1 (and s2), (K, dim) float64
        w0 = self._white(1)[0]
        self.s = [w0] if order == 1 else [w0 / self.b, w0 / self.b ** 2]   # stationary variances
        self._out, self._row = np.zeros((0, K, dim), np.float32), 0
        for _ in range(int(np.ceil(4.0 / max(1e-3, 1.0 - rho))) if order == 2 else 0):
            self.next()

    def _white(self, n):
        """The next n frames of white draws (n, K, dim) float64: one draw per take, the same numbers
        as n draws of one frame (a Generator's stream does not depend on how it is split)."""
        return np.stack([r.standard_normal((n, self.dim)) for r in self.rngs], axis=1)

    def _refill(self):
        N, K, dim = WHITE_CHUNK, len(self.rngs), self.dim
        w = self._white(N).reshape(N, K * dim)
        if self.order == 1:
            w *= self.b
        # every stage's output over the chunk from the white draws and the state it starts in
        start = np.concatenate([st.reshape(1, K * dim) for st in self.s], axis=0)   # (order, K dim)
        out = self.A[-1] @ w + self.a[-1] @ start
        if self.order == 2:
            self.s = [(self.A[0][-1] @ w + self.a[0][-1] @ start).reshape(K, dim), out[-1].reshape(K, dim)]
        else:
            self.s = [out[-1].reshape(K, dim)]
        self._out = (out * self.scale).astype(np.float32).reshape(N, K, dim)
        self._row = 0

    def next(self):
        """The next frame's draws (K, dim) float32: a row of the current chunk, handed out once (the
        caller may scale it in place); a new chunk is a new array, so earlier rows stay as they were."""
        if self._row >= self._out.shape[0]:
            self._refill()
        self._row += 1
        return self._out[self._row - 1]


def _chunk_filters(rho, order, n):
    """The filter of SmoothNoise over n frames as matrices: stage k's outputs (n, K dim) =
    A[k] @ white (n, K dim) + a[k] @ state (order, K dim), state = the stages' values before the chunk.
    Stage 1: s1_t = rho^(t+1) s1 + sum_j<=t rho^(t-j) w_j; stage 2 (s2 = rho s2 + s1):
    s2_t = rho^(t+1) s2 + (t+1) rho^(t+1) s1 + sum_j<=t (t-j+1) rho^(t-j) w_j."""
    t = np.arange(n)
    lag = t[:, None] - t[None, :]
    low = lag >= 0
    pw = np.where(low, rho ** np.maximum(lag, 0), 0.0)
    decay = rho ** (t + 1.0)
    A = [pw]
    a = [decay[:, None] * np.eye(1, order, 0)]
    if order == 2:
        A.append(np.where(low, (lag + 1.0) * pw, 0.0))
        a.append(np.stack([(t + 1.0) * decay, decay], axis=1))
    return A, a


CONTROL_GAIN = 8.0        # feedback gain of the melody control (see ControlLoop); 0 = open loop
LEVEL_TAU_S = 0.1         # time constant of the running estimate of the dance's own melody level
NOISE_FOLLOW = 0.125      # per unit of gain: log sampling-spread change per style std of melody error
NOISE_RANGE = (0.5, 1.5)  # bounds of that spread factor
INTEGRAL = 2.0            # weight of the error's leaky integral (per second) in the feedback ...
INTEGRAL_TAU_S = 1.0      # ... of this time constant


def _speed_index(model):
    """(sp, mean, std, window): the melody joints' velocity dims (features.melody_speed_index) and
    their normalisation; window = (columns, std, mean) over the velocity dims from the first melody
    joint's to the last one's, std and mean 0 on the joints between that are not melody joints
    (their speed reads 0): what _melody_speed reads, a slice instead of a gather."""
    sp = features.melody_speed_index(model.skel)
    lo, hi = int(sp.min()), int(sp.max()) + 1          # whole joints: sp holds v0 + 3 j + (0, 1, 2)
    w_std, w_mean = np.zeros(hi - lo, np.float32), np.zeros(hi - lo, np.float32)
    w_std[sp.ravel() - lo] = model.std[sp.ravel()]
    w_mean[sp.ravel() - lo] = model.mean[sp.ravel()]
    return sp, model.mean[sp], model.std[sp], (slice(lo, hi), w_std, w_mean)


def _melody_speed(loop, frame):
    """The melody joints' speeds summed (K,) from normalised feature frames (K, D); loop carries
    sp_window (_speed_index)."""
    cols, std, mean = loop.sp_window
    v = frame[:, cols] * std
    v += mean
    v *= v
    return np.add.reduce(np.sqrt(np.add.reduce(v.reshape(len(v), -1, 3), axis=-1)), axis=-1)   # norms
    # summed; the ufunc's reduce directly, without ndarray.sum's Python wrapper (2 us a call)


GUARD_FLOOR_STD = 1.0     # random mode: the level under which sampling widens, in style stds below the mean
GUARD_TAU_S = 5.0         # ... measured as an exponential average over this time (natural pauses are shorter)
GUARD_FOLLOW = 1.0        # log spread change per style std under that floor
GUARD_MAX = 2.0           # the most it widens
GUARD_EVERY = 4           # frames between its updates (a 5 s average needs no more; 13 us per update)


class EnergyGuard:
    """Random mode (control off): keeps a take out of the standstill it can fall into.

    Without a melody the take's level is free, and a take that settles into swaying in place stays
    there for minutes (measured: 10-minute takes with minutes at 2.1-2.6 m/s, the style's 5th
    percentile being 3.3, salsa). The guard widens the sampling spread while the take's level,
    averaged over GUARD_TAU_S, is under the style's mean minus GUARD_FLOOR_STD stds: the same lever
    as ControlLoop's spread, with no control signal, so the model stays in its random mode.
    update() is called every GUARD_EVERY frames; noise_gain holds in between.
    """

    def __init__(self, model, style, batch):
        self.sp, self.sp_mean, self.sp_std, self.sp_window = _speed_index(model)
        st = model.melody_stats[style]
        self.std = max(float(st["std"]), 1e-6)
        self.floor = float(st["mean"]) - GUARD_FLOOR_STD * self.std
        self.alpha = 1.0 - np.exp(-GUARD_EVERY / (GUARD_TAU_S * model.fps))
        self.start = model.seed_frames
        self.level = None
        self.noise_gain = np.ones((batch, 1), np.float32)

    def update(self, t, prev_frame):
        """From prev_frame (K, D), the last normalised frame of frame t: level and noise_gain (K, 1)."""
        inst = _melody_speed(self, prev_frame)
        self.level = inst if self.level is None else self.level + self.alpha * (inst - self.level)
        under = np.maximum(self.floor - self.level, 0.0) if t >= self.start else np.zeros_like(self.level)
        self.noise_gain = np.exp(np.minimum(GUARD_FOLLOW / self.std * under, np.log(GUARD_MAX))).astype(np.float32)[:, None]


class ControlLoop:
    """The melody control signal, closed around the dance being generated.

    Training feeds the model L(t + k*dt) - L(t) of the data (the paper's trend signal), where the
    dance's own level L(t) and the requested one are the same curve. At synthesis time they are
    not: a take that is slower than requested would be told "stay flat" forever. So the signal is
    the requested trend plus gain * (the error + INTEGRAL * its leaky integral), the error being
    requested L(t) minus the take's own running level, estimated causally from the sampled joint
    speeds (an exponential average, LEVEL_TAU_S); the integral removes the steady offset of a
    style that resists a level (a salsa take held below a high request).
    The same error also sets how widely the next frame is sampled around the predicted mean
    (`noise_gain`, exp(gain * NOISE_FOLLOW * error / style std), bounded by NOISE_RANGE): the mean
    frame moves less than the data, the spread adds motion, so a take that is too slow is sampled
    wider and one that is too fast narrower. With gain 0 this is exactly the open-loop trend of the
    requested line at the user's temperature. benchmarks/control.py measures the effect (Pearson r
    of requested vs produced melody line).
    """

    def __init__(self, model, target, gain, style, noise_follow=NOISE_FOLLOW, integral=None):
        """integral: weight of the error's leaky integral; None = INTEGRAL."""
        if not np.isfinite(gain) or gain < 0:
            raise InputError(f"control gain must be >= 0, got {gain}")
        self.trend = melody_mod.control_signal(target, model.fps)            # (T, P)
        self.target = target
        self.gain = float(gain)
        self.scale = model.control_scale
        self.start = model.seed_frames
        self.P = self.trend.shape[1]
        w = model.net.cond_rows(slice(0, self.P))                           # melody rows of the 1x1 convs
        # the feedback is the same error on every trend point: its terms are error * this row
        self.w_feedback = ((self.gain / self.scale) * w.sum(axis=0, dtype=np.float64)).astype(np.float32)
        self.sp, self.sp_mean, self.sp_std, self.sp_window = _speed_index(model)            # (M, 3) vel dims
        self.alpha = float(1.0 - np.exp(-1.0 / (LEVEL_TAU_S * model.fps)))
        self.leak = float(np.exp(-1.0 / (INTEGRAL_TAU_S * model.fps)))
        self.integral_k = (INTEGRAL if integral is None else float(integral)) / model.fps
        if not np.isfinite(noise_follow) or noise_follow < 0:
            raise InputError(f"noise follow must be >= 0, got {noise_follow}")
        self.noise_k = float(self.gain * noise_follow / max(float(model.melody_stats[style]["std"]), 1e-6))
        self._target = [float(v) for v in target]
        self._gain_bounds = float(np.log(NOISE_RANGE[0])), float(np.log(NOISE_RANGE[1]))
        self.level = None          # per take (Python floats), from the first frame on
        self.integral = None
        self.noise_gain = None

    def _start(self, K):
        """The first frame's state and buffers for a batch of K takes (the loop does not know K before)."""
        self.integral = [0.0] * K
        self.noise_gain = np.ones((K, 1), np.float32)
        self._gain_flat = self.noise_gain[:, 0]
        self._fb = np.zeros(K, np.float32)
        self._fb_col = self._fb[:, None]
        self._terms = np.zeros((K, len(self.w_feedback)), np.float32)

    def open_loop(self):
        """(T, P) the requested trend in the model's units: the part of the melody inputs known in
        advance, which generate() puts into the precomputed conditioning (see add)."""
        return self.trend / self.scale

    def _error(self, t, prev_frame):
        """The feedback (K,) at frame t: requested minus own level (0 in the seed frames) plus INTEGRAL
        times its leaky integral; updates the level from prev_frame (K, D), the last normalised
        frame, and sets noise_gain (K, 1) from the error alone. Returns a buffer of the loop's.
        The state is a few Python floats per take: on K values a numpy call costs 1-1.5 us while the
        step streams the weights through the caches, a float operation tens of nanoseconds."""
        inst = _melody_speed(self, prev_frame).tolist()
        K = len(inst)
        if self.level is None or len(self.level) != K:
            self._start(K)
            self.level = inst
        else:
            a = self.alpha
            self.level = [lv + a * (x - lv) for lv, x in zip(self.level, inst)]
        req = self._target[t] if t >= self.start else None
        lo, hi = self._gain_bounds
        nk, leak, ik, integral = self.noise_k, self.leak, self.integral_k, self.integral
        gains, fbs = [], []
        for k, lv in enumerate(self.level):
            e = 0.0 if req is None else req - lv
            x = nk * e                          # noise_gain = exp(noise_k error), bounded (log-side: no overflow)
            gains.append(math.exp(lo if x < lo else hi if x > hi else x))
            integral[k] = integral[k] * leak + e
            fbs.append(e + ik * integral[k])
        self._gain_flat[:] = gains
        self._fb[:] = fbs
        return self._fb

    def signal(self, t, prev_frame):
        """The melody inputs (K, P) of the control for frame t, in the model's units; prev_frame (K, D)
        is the last normalised frame (seed or sampled), whose joint speeds update the level.
        Also sets noise_gain (K, 1), the factor on the sampling spread of frame t."""
        error = self._error(t, prev_frame).astype(np.float64)
        return ((self.trend[t][None] + self.gain * error[:, None]) / self.scale).astype(np.float32)

    def add(self, cond_t, t, prev_frame):
        """cond_t, the conditioning terms of frame t (net.cond_terms) with open_loop() already in
        their melody inputs, plus the feedback: the same terms as signal() would give, two calls
        instead of a matrix product. The result is this loop's buffer, overwritten next frame."""
        self._error(t, prev_frame)
        terms = self._terms
        np.multiply(self._fb_col, self.w_feedback, terms)
        np.add(terms, cond_t, terms)
        return terms


@dataclass(frozen=True)
class Settings:
    """How a take is sampled; a take is a function of (weights, style, input, Settings, seed, take).

    temperature: scale on the predicted sigma. foot_lock: pin feet in contact (footlock).
    noise_correlation / noise_order: SmoothNoise's pole and order. control_gain: feedback of the
    melody control (ControlLoop; 0 = the paper's open-loop trend). noise_follow: how much the
    melody error widens or narrows the sampling (0 = the temperature throughout).
    melody_source: "curve" (drawn: mapped linearly) or "music" (audio/MIDI: mapped by rank).
    """
    temperature: float = 1.0
    foot_lock: bool = True
    noise_correlation: float = NOISE_CORRELATION
    noise_order: int = NOISE_ORDER
    control_gain: float = CONTROL_GAIN
    noise_follow: float = NOISE_FOLLOW
    melody_source: str = "curve"

    @classmethod
    def of(cls, settings=None, **overrides):
        """settings (or the defaults) with the overrides that are not None."""
        base = settings or cls()
        extra = set(overrides) - set(cls.__dataclass_fields__)
        if extra:
            raise TypeError(f"unknown settings: {', '.join(sorted(extra))}")
        return replace(base, **{k: v for k, v in overrides.items() if v is not None})


MAX_SEED = 2 ** 63 - 1


def _check_seed(seed):
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) <= MAX_SEED:
        raise InputError(f"seed must be an integer from 0 to 2**63 - 1, got {seed!r}")
    return int(seed)


def _take_numbers(takes, take):
    """take None: all of 0 .. takes-1; else only take number `take` (1-based) of such a batch."""
    if take is None:
        return list(range(takes))
    if isinstance(take, bool) or not isinstance(take, (int, np.integer)) or not 1 <= take <= MAX_TAKES:
        raise InputError(f"take must be a take number from 1 to {MAX_TAKES}, got {take!r}")
    return [int(take) - 1]


def generate(style, seconds, seed=0, takes=1, *, take=None, melody=None, seed_motion=None, model=None,
             progress=None, cancel=None, settings=None, **overrides):
    """Make `takes` dances of `seconds` in `style` (see generate_steps); returns [Motion].
    overrides: Settings fields (temperature=..., foot_lock=...), None meaning the default."""
    it = generate_steps(style, seconds, seed, takes, take=take, melody=melody, seed_motion=seed_motion,
                        model=model, settings=Settings.of(settings, **overrides))
    while True:
        try:
            frac = next(it)
        except StopIteration as done:
            if progress is not None:
                progress(1.0)
            return done.value
        if cancel is not None and cancel():
            it.close()
            raise Cancelled("generation cancelled")
        if progress is not None:
            progress(frac)


def generate_steps(style, seconds, seed=0, takes=1, *, take=None, melody=None, seed_motion=None, model=None,
                   settings=None):
    """Generator form of generate(): yields progress fractions, returns [Motion] (StopIteration.value).

    melody: None (random dance) or a relative curve sampled at the model fps (music, MIDI or
    drawn melody line), mapped onto the style's melody range as settings.melody_source says
    (see requested_line).
    seed_motion: None (seed clips from the training data, chosen by `seed`) or (seed_frames, D)
    feature frames (see seed_from_motion).
    take: None for takes 1..`takes`, or one take number: that take alone, the same dance as in
    the batch. Each take has its own random stream (seed, take number) and runs alone (batch 1)
    with one BLAS thread (core.blas), so its floats do not depend on the batch, on which other
    takes ran, or on the thread count (tests/test_synth.py checks all three).
    Each frame is sampled from the predicted N(mu, (temperature * sigma)^2); the standard normal
    draws vary smoothly between frames (SmoothNoise: `noise_order` 1 or 2 poles at
    `noise_correlation`), marginally N(0, 1) as in the paper, but without the frame-to-frame jitter
    that independent draws put into the joints (measured: mean joint acceleration 3.6-5.5x the
    data's with order 1 at 0.95, 1.3-1.8x with order 2 at 0.9). Correlation 0 gives independent draws.
    """
    model = model or load_model()
    st = settings or Settings()
    seconds = _check_params(model, style, seconds, takes, st.temperature)
    seed = _check_seed(seed)
    numbers = _take_numbers(takes, take)
    T = int(round(seconds * model.fps))
    if seed_motion is not None:
        sm = np.asarray(seed_motion, np.float32)
        if sm.shape != (model.seed_frames, model.D) or not np.all(np.isfinite(sm)):
            raise InputError(f"seed motion must be finite ({model.seed_frames}, {model.D}) feature frames")
    elif model.seed_clips(style) is None:
        raise InputError(f"the weights carry no seed clips for {style!r}; pass a seed motion")
    target = requested_line(model, style, melody, T, st.melody_source) if melody is not None else None
    out = []
    with blas.pinned(1):
        for i, k in enumerate(numbers):
            X = yield from _sample_take(model, style, T, target, seed_motion, np.random.default_rng([seed, k]),
                                        st, k, (i, len(numbers)))
            out.append(_motion(model, style, seed, k, X, target, st))
    return out


def _sample_take(model, style, T, target, seed_motion, rng, st, k, place):
    """Take k's normalised feature frames (T, D), sampled frame by frame; yields progress
    (i + t / T) / n, place = (i, n). rng: the take's own stream (the seed clip, then the noise)."""
    i, n = place
    S = model.seed_frames
    X = np.zeros((1, T, model.D), np.float32)
    if seed_motion is not None:
        X[:, :S] = (np.asarray(seed_motion, np.float32) - model.mean) / model.std
    else:
        clips = model.seed_clips(style)
        X[:, :S] = (clips[int(rng.integers(len(clips)))] - model.mean) / model.std
    # control: the parts known in advance (requested trend, control flag, style) are precomputed;
    # the melody feedback is added per frame, closed-loop (see ControlLoop)
    loop = ControlLoop(model, target, st.control_gain, style, st.noise_follow) if target is not None else None
    guard = EnergyGuard(model, style, 1) if loop is None else None
    onehot = np.zeros(len(model.styles))
    onehot[model.style_index(style)] = 1.0
    P = model.cfg["control_points"]
    net = model.net
    # the control flag and style are the same every frame: their terms are one row; the requested
    # trend (melody only) adds its rows' terms per chunk of frames
    on = 1.0 if loop is not None else 0.0
    static_terms = net.cond_terms(np.concatenate([np.zeros(P), [on], onehot]).astype(np.float32))[None]
    trend = loop.open_loop().astype(np.float32) if loop is not None else None
    w_trend = net.cond_rows(slice(0, P))
    state = net.init_state(1)
    Dc = model.D - 2
    cts = None
    noise = SmoothNoise([rng], Dc, st.noise_correlation, st.noise_order)
    zero_logits = np.zeros((1, 2), np.float32)
    temperature = st.temperature
    for t in range(1, T):
        if loop is not None:
            if (t - 1) % COND_CHUNK == 0:   # (frames, 1, N): a frame's row broadcasts over the takes
                cts = (trend[t:t + COND_CHUNK] @ w_trend + static_terms)[:, None]
                base = t
            cond_t = loop.add(cts[t - base], t, X[:, t - 1])
        else:
            cond_t = static_terms
            if t % GUARD_EVERY == 0:
                guard.update(t, X[:, t - 1])
        mu, ls, lg = net.step(state, X[:, t - 1], cond_t)
        if t >= S:
            eps = noise.next()
            eps *= loop.noise_gain if loop is not None else guard.noise_gain
            frame = X[:, t, :Dc]                # mu + temperature * sigma * eps, in place
            np.exp(ls, frame)
            if temperature != 1.0:
                frame *= temperature
            np.multiply(frame, eps, frame)
            np.add(frame, mu, frame)
            np.heaviside(lg, zero_logits, X[:, t, Dc:])  # contacts: 1 where the logit > 0, else 0
        if t % 64 == 0:
            if not np.isfinite(X[0, t]).all():   # weights that blow up: stop now, not after minutes
                _check_finite(model, X[0, :t + 1], k)
            yield (i + t / T) / n  # a generator: the modal operator steps it and can stop it
    return X[0]


def _check_finite(model, X, k):
    bad = ~np.isfinite(X).all(axis=1)
    if bad.any():
        raise WeightsError(f"{model.path}: the model produced non-finite values from frame {int(np.argmax(bad))} "
                           f"of take {k + 1}; these weights are not usable")


def _motion(model, style, seed, k, X, target, st):
    """Normalised frames (T, D) of take k -> Motion (decoded, feet locked, melody line measured).
    Non-finite frames (weights that blow up) are an error, never a file full of nan."""
    _check_finite(model, X, k)
    feats = X.astype(np.float64) * model.std + model.mean
    rot, root, contacts = features.decode(model.skel, feats)
    if not (np.isfinite(rot).all() and np.isfinite(root).all()):
        raise WeightsError(f"{model.path}: the decoded take {k + 1} is not finite; these weights are not usable")
    contacts = (contacts > 0.5).astype(np.float64)
    if st.foot_lock:
        rot = footlock.lock_feet(model.skel, rot, root, contacts)
    line = melody_mod.motion_melody_line(model.skel, rot, root, model.fps)
    info = {}
    S = model.seed_frames
    if target is not None and np.std(target[S:]) > 1e-9 and np.std(line[S:]) > 1e-9:
        info["melody_r"] = float(np.corrcoef(target[S:], line[S:])[0, 1])
    return Motion(model.skel, rot, root, contacts, model.fps, style, seed, k, line, target, info)
