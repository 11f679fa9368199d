"""The sampling loop: frames drawn one by one from TC-LSTM's predicted Gaussian, with the control
closed around them. Synthesis (synth.generate, one take at a time) and the control fine-tune
(training/finetune_control.py, a batch of training windows) both run this one loop, so the
fine-tune dances exactly as synthesis does.
"""
from dataclasses import dataclass, replace

import numpy as np

from .beatpick import CANDIDATES as BEAT_CANDIDATES, MELODY_WEIGHT as BEAT_PICK_MELODY
from .control import CONTROL_GAIN, GUARD_EVERY, INTEGRAL, NOISE_FOLLOW, ControlLoop, EnergyGuard
from .errors import WeightsError
from .weights import PHASE_CHANNELS
from .noise import NOISE_CORRELATION, NOISE_ORDER, SmoothNoise

COND_CHUNK = 64                # frames of control-conv terms computed at once (640 KB: stays in L2)
PROGRESS_EVERY = 64            # frames between the loop's yields (progress, cancel, finiteness check)


@dataclass(frozen=True)
class Settings:
    """How a take is sampled; a take is a function of (weights, style, input, Settings, seed, take).

    temperature: scale on the predicted sigma. foot_lock: pin feet in contact (footlock; as firmly
    as the weights' pin_strength for the style).
    noise_correlation / noise_order: SmoothNoise's pole and order. control_gain: feedback of the
    melody control (ControlLoop; 0 = the paper's open-loop trend); control_integral: the weight
    of its leaky integral. noise_follow: how much the melody error widens or narrows the sampling
    (0 = the temperature throughout). melody_source: "curve" (drawn: mapped linearly) or "music"
    (audio/MIDI: mapped by rank). beat_sync: 0..1, how far the take is put on the music's beats
    (core.beatsync: a melody-driven take nudged onto the steps, a random one re-timed; 0 = off;
    needs beats passed to generate); above 0, weights with the beat-phase input are also told
    the beat while sampling. beat_candidates: a melody-driven take with Beat Sync on is sampled
    as this many candidates, the one on the beat kept every core.beatpick.SEGMENT_S (1: the nudge
    alone); beat_pick_melody: how much the pick weighs following the melody line against the
    beats (beat_sync weighs the beats).
    keep_on_stage: keep the hips within the style's floor area, easing the slow wandering (core.stage; False: free).
    dejitter: smooth the generated frames down to the style's 7-15 Hz share (core.dejitter).
    keep_moving: a random take that stands still goes on as a fresh take (synth.still_start).
    clean_start: a fresh take whose first seconds pop (core.seam.seam_ratio over SEAM_BOUND) is
    drawn again from its own next stream, up to synth.REDRAWS times, the calmest start kept.
    reread: for the styles the weights name (reread_temperature), each sampled frame's velocity,
    angular velocity and position features are re-derived from its own rotations and root
    (features.rederive) before the network reads it, and the take is sampled at that style's
    temperature times `temperature`. The network's sampled velocities claim other speeds than its
    rotations show; told its true ones, it runs away at full temperature (docs/experiments.md).
    The control fine-tune samples without it (its torch pass re-derives the frames as drawn).
    """
    temperature: float = 1.0
    foot_lock: bool = True
    noise_correlation: float = NOISE_CORRELATION
    noise_order: int = NOISE_ORDER
    control_gain: float = CONTROL_GAIN
    control_integral: float = INTEGRAL
    noise_follow: float = NOISE_FOLLOW
    melody_source: str = "curve"
    beat_sync: float = 0.0
    beat_candidates: int = BEAT_CANDIDATES
    beat_pick_melody: float = BEAT_PICK_MELODY
    keep_on_stage: bool = True
    dejitter: bool = True
    keep_moving: bool = True
    clean_start: bool = True
    reread: bool = True

    @classmethod
    def of(cls, settings=None, **overrides):
        """settings (or the defaults) with the overrides that are not None."""
        base = settings or cls()
        extra = set(overrides) - set(cls.__dataclass_fields__)
        if extra:
            raise TypeError(f"unknown settings: {', '.join(sorted(extra))}")
        return replace(base, **{k: v for k, v in overrides.items() if v is not None})


class Record:
    """What the fine-tune needs of a batch's loop: control inputs C (B, T, cond_dim) and the scaled
    draws E (B, T, Dc) of every frame, so a torch pass can re-derive the sampled frames."""

    def __init__(self, B, T, cond_dim, Dc):
        self.C = np.zeros((B, T, cond_dim), np.float32)
        self.E = np.zeros((B, T, Dc), np.float32)


def sample_frames(model, style, X, targets, rngs, st, record=None, name="take", phases=None, pick=None):
    """Fill X (B, T, D), normalised feature frames whose first seed_frames are given, frame by frame.

    targets: None (random dance: control off, EnergyGuard) or B requested melody lines (T,) in
    style units, one ControlLoop each. rngs: one Generator per row (its noise stream). st: Settings.
    phases: None or B beat phases (T, 2) (beatsync.phase_channels), for weights with the beat-phase
    input and a melody to follow; without them that input is 0 (off).
    pick: None, or a core.beatpick.BeatPick: the B rows are candidates of one take (melody-driven),
    and every pick.every frames all go on from the one pick chooses; at the end every row is it.
    record: a Record to fill, or None. A generator: yields t / T every PROGRESS_EVERY frames (the
    modal operator steps it and can stop it); returns X. Weights that blow up raise WeightsError
    at the next yield, not minutes later.
    """
    B, T, D = X.shape
    S = model.seed_frames
    net = model.net
    P = model.cfg["control_points"]
    Dc = D - 2
    loops = [ControlLoop(model, targets[b], st.control_gain, style, st.noise_follow, integral=st.control_integral)
             for b in range(B)] if targets is not None else None
    guard = EnergyGuard(model, style, B) if loops is None else None
    onehot = np.zeros(len(model.styles))
    onehot[model.style_index(style)] = 1.0
    on = 1.0 if loops is not None else 0.0
    n_phase = net.cond_dim - P - 1 - len(onehot)          # the beat-phase inputs (last), if any
    if phases is not None and (loops is None or n_phase != len(PHASE_CHANNELS)):
        raise ValueError("a beat phase needs weights with the beat-phase input and melody targets")
    static_in = np.concatenate([np.zeros(P), [on], onehot, np.zeros(n_phase)]).astype(np.float32)
    # the control flag and style are the same every frame: their terms are one row; the requested
    # trend (melody only) adds its rows' terms per chunk of frames, the feedback per frame
    static_terms = net.cond_terms(static_in)[None]
    trends = [lp.open_loop().astype(np.float32) for lp in loops] if loops is not None else None
    w_trend = net.cond_rows(slice(0, P))
    if phases is not None:      # the phase joins the trend as known-in-advance inputs
        trends = [np.concatenate([tr, np.asarray(ph, np.float32)], axis=1) for tr, ph in zip(trends, phases)]
        w_trend = np.concatenate([w_trend, net.cond_rows(slice(net.cond_dim - n_phase, net.cond_dim))])
    if record is not None:
        record.C[:, :] = static_in
        if phases is not None:
            record.C[:, :, -n_phase:] = np.asarray(phases, np.float32)
    state = net.init_state(B)
    noise = SmoothNoise(rngs, Dc, st.noise_correlation, st.noise_order)
    zero_logits = np.zeros((B, 2), np.float32)
    cond_rows = np.zeros((B, static_terms.shape[1]), np.float32) if B > 1 else None
    reread = st.reread and record is None and style in model.reread_temperature
    temperature = st.temperature * (model.reread_temperature[style] if reread else 1.0)
    if reread:
        from .features import layout, rederive
        lay = layout(len(model.skel.names))
        derived = np.concatenate([np.arange(*lay[k]) for k in ("angvel", "pos", "vel")])
        mean, std = model.mean.astype(np.float64), model.std.astype(np.float64)
    cts = None
    branched = 0                # the rows (pick's candidates) are one take before this frame
    for t in range(1, T):
        if loops is not None:
            if (t - 1) % COND_CHUNK == 0:   # (frames, 1, N) per row
                cts = [(tr[t:t + COND_CHUNK] @ w_trend + static_terms)[:, None] for tr in trends]
                base = t
            if B == 1:
                cond_t = loops[0].add(cts[0][t - base], t, X[:, t - 1])
            else:
                for b, lp in enumerate(loops):
                    cond_rows[b] = lp.add(cts[b][t - base], t, X[b:b + 1, t - 1])[0]
                cond_t = cond_rows
            if record is not None:
                for b, lp in enumerate(loops):
                    record.C[b, t, :P] = lp.inputs(t)
        else:
            cond_t = static_terms
            if t % GUARD_EVERY == 0:
                guard.update(t, X[:, t - 1])
        mu, ls, lg = net.step(state, X[:, t - 1], cond_t)
        if t >= S:
            eps = noise.next()
            if loops is None:
                eps *= guard.noise_gain
            elif B == 1:
                eps *= loops[0].noise_gain
            else:
                eps *= np.concatenate([lp.noise_gain for lp in loops])
            if record is not None:
                record.E[:, t] = eps
            frame = X[:, t, :Dc]                # mu + temperature * sigma * eps, in place
            np.exp(ls, frame)
            if temperature != 1.0:
                frame *= temperature
            np.multiply(frame, eps, frame)
            np.add(frame, mu, frame)
            np.heaviside(lg, zero_logits, X[:, t, Dc:])  # contacts: 1 where the logit > 0, else 0
            if reread:
                f = rederive(model.skel, X[:, t - 1] * std + mean, X[:, t] * std + mean, model.fps)
                X[:, t, derived] = (f[:, derived] - mean[derived]) / std[derived]
        if pick is not None and pick.due(t):
            _branch(net, state, noise, loops, X, t, pick.choose(X, t), branched)
            branched = t + 1
        if t % PROGRESS_EVERY == 0:
            if not np.isfinite(X[:, t]).all():
                check_finite(model, X[:, :t + 1], name)
            yield t / T
    if pick is not None:
        X[:] = X[pick.choose(X, T - 1, final=True)]
    return X


def _branch(net, state, noise, loops, X, t, j, since):
    """Every row goes on from row j after frame t: its frames, network state, noise and loop. The
    rows are one take before frame `since` (the last branch), so only the frames after it are copied:
    copying the whole history made a 20-minute take's 1,800 picks quadratic."""
    X[:, since:t + 1] = X[j, since:t + 1]
    net.copy_take(state, j)
    noise.copy_take(j)
    for lp in loops:
        if lp is not loops[j]:
            lp.copy_state(loops[j])


def check_finite(model, X, name="take"):
    """X (..., T, D): raise WeightsError naming the first non-finite frame."""
    bad = ~np.isfinite(X).all(axis=-1)
    if bad.any():
        frame = int(np.argmax(bad.reshape(-1, bad.shape[-1]).any(axis=0)))
        raise WeightsError(f"{model.path}: the model produced non-finite values from frame {frame} of {name}; "
                           "these weights are not usable")


def run(gen):
    """Drive a sampling generator to its end; its return value."""
    while True:
        try:
            next(gen)
        except StopIteration as done:
            return done.value
