"""The control around the sampling loop: ControlLoop (the melody control, closed around the take
being generated) and EnergyGuard (random mode: keeps a take out of a standstill). Both read the
take's own melody level from its sampled joint speeds (_speed_index, _melody_speed)."""
import math

import numpy as np

from . import features, melody as melody_mod
from .errors import InputError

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
    return np.add.reduce(np.sqrt(np.add.reduce(v.reshape(len(v), len(std) // 3, 3), axis=-1)), axis=-1)   # norms
    # summed; the ufunc's reduce directly, without ndarray.sum's Python wrapper (2 us a call)


class _Window:
    def __init__(self, model):
        self.sp_window = _speed_index(model)[3]


def melody_level(model, frames):
    """(K,) the take's own melody level per frame (the melody joints' speeds summed, m/s, as the
    loops read it) from normalised feature frames (K, D); synth.still_start reads it too."""
    return _melody_speed(_Window(model), frames)


GUARD_FLOOR_STD = 1.0     # random mode: the level under which sampling widens, in style stds below the mean
GUARD_TAU_S = 5.0         # ... measured as an exponential average over this time (natural pauses are shorter)
GUARD_FOLLOW = 1.0        # log spread change per style std under that floor
GUARD_MAX = 2.0           # the most it widens
GUARD_EVERY = 4           # frames between its updates (a 5 s average needs no more; 13 us per update)
GUARD_CEIL_STD = 2.0      # ... and the level over which it narrows, in style stds above the mean
GUARD_MIN = 0.25          # the most it narrows


class EnergyGuard:
    """Random mode (control off): keeps a take out of the standstill it can fall into.

    Without a melody the take's level is free, and a take that settles into swaying in place stays
    there for minutes (measured: 10-minute takes with minutes at 2.1-2.6 m/s, the style's 5th
    percentile being 3.3, salsa). The guard widens the sampling spread while the take's level,
    averaged over GUARD_TAU_S, is under the style's mean minus GUARD_FLOOR_STD stds: the same lever
    as ControlLoop's spread, with no control signal, so the model stays in its random mode. It
    also narrows the spread while the level is over the mean plus GUARD_CEIL_STD stds: a take can
    run away the other way too (measured: a random rumba take at 4 stds over the style's mean
    for its whole 30 s, a joint above 6 body heights a second in 65 frames).
    update() is called every GUARD_EVERY frames; noise_gain holds in between.
    """

    def __init__(self, model, style, batch):
        self.sp, self.sp_mean, self.sp_std, self.sp_window = _speed_index(model)
        st = model.melody_stats[style]
        self.std = max(float(st["std"]), 1e-6)
        self.floor = float(st["mean"]) - GUARD_FLOOR_STD * self.std
        self.ceil = float(st["mean"]) + GUARD_CEIL_STD * self.std
        self.alpha = 1.0 - np.exp(-GUARD_EVERY / (GUARD_TAU_S * model.fps))
        self.start = model.seed_frames
        self.level = None
        self.noise_gain = np.ones((batch, 1), np.float32)

    def update(self, t, prev_frame):
        """From prev_frame (K, D), the last normalised frame of frame t: level and noise_gain (K, 1)."""
        inst = _melody_speed(self, prev_frame)
        self.level = inst if self.level is None else self.level + self.alpha * (inst - self.level)
        if t >= self.start:
            push = np.maximum(self.floor - self.level, 0.0) - np.maximum(self.level - self.ceil, 0.0)
        else:
            push = np.zeros_like(self.level)
        self.noise_gain = np.exp(np.clip(GUARD_FOLLOW / self.std * push, np.log(GUARD_MIN),
                                         np.log(GUARD_MAX))).astype(np.float32)[:, None]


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

    def copy_state(self, other):
        """This loop goes on from where `other` (same request) is: its level and integral."""
        self.level, self.integral = list(other.level), list(other.integral)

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

    def inputs(self, t):
        """The melody inputs (P,) of frame t as the last add() or signal() fed them, in the model's
        units (what the fine-tune records for its torch pass)."""
        return ((self.trend[t] + self.gain * float(self._fb[0])) / self.scale).astype(np.float32)

    def add(self, cond_t, t, prev_frame):
        """cond_t, the conditioning terms of frame t (net.cond_terms) with open_loop() already in
        their melody inputs, plus the feedback: the same terms as signal() would give, two calls
        instead of a matrix product. The result is this loop's buffer, overwritten next frame."""
        self._error(t, prev_frame)
        terms = self._terms
        np.multiply(self._fb_col, self.w_feedback, terms)
        np.add(terms, cond_t, terms)
        return terms

