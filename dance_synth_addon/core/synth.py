"""generate(): the one entry the operators, the CLI and the tests call to make dance.

Random dance (melody=None) and melody-controlled dance (a music, MIDI or drawn melody line) are
one model with the control switched on or off. Output: one Motion per take.
"""
import numpy as np

from . import beatpick, beats as beats_mod, beatsync, blas, dejitter, features, footlock, melody as melody_mod, seam, skeleton, stage
from .control import CONTROL_GAIN, melody_level
from .errors import Cancelled, InputError, WeightsError
from .model import Model, Motion, load_model, seed_from_motion
from .sampling import Settings, check_finite, sample_frames

__all__ = ["generate", "generate_steps", "requested_line", "Settings", "Motion", "Model", "load_model",
           "seed_from_motion", "CONTROL_GAIN", "MAX_TAKES", "MAX_SECONDS", "MAX_SEED"]   # with the names of
# model.py and sampling.py that callers of generate() meet

MAX_TAKES = 16
MAX_SECONDS = 30 * 60          # 30 minutes; memory is O(frames x features) per take, model state O(1)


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
WARMUP_S = 0.5                 # a fresh take starts this long after its seed clip (see generate_steps)
STEP_S = 0.75                  # a style's step interval when its weights do not state it (data: 0.6-1.0 s)


def requested_line(model, style, melody, n_frames, source="curve"):
    """A relative melody curve at the model rate -> the requested dance melody line (style units).

    source "curve" (drawn, preset, CSV): the curve's 5th..95th percentile range maps linearly onto
    the style's (melody.fit_to_style), so the drawn shape is what is asked for. "music" (audio or
    MIDI melody lines, whose units are arbitrary): mapped by distribution (melody.match_to_style).
    """
    if source not in MELODY_SOURCES:
        raise InputError(f"melody source must be one of {', '.join(MELODY_SOURCES)}, got {source!r}")
    v = melody_mod.hold_to(melody_mod.check_curve(melody), n_frames)    # cut, or held to cover the dance
    fit = melody_mod.match_to_style if source == "music" else melody_mod.fit_to_style
    return fit(v, model.melody_stats[style])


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
             progress=None, cancel=None, settings=None, beats=None, **overrides):
    """Make `takes` dances of `seconds` in `style` (see generate_steps); returns [Motion].
    overrides: Settings fields (temperature=..., foot_lock=...), None meaning the default."""
    it = generate_steps(style, seconds, seed, takes, take=take, melody=melody, seed_motion=seed_motion,
                        model=model, settings=Settings.of(settings, **overrides), beats=beats)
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
                   settings=None, beats=None):
    """Generator form of generate(): yields progress fractions, returns [Motion] (StopIteration.value).

    melody: None (random dance) or a relative curve sampled at the model fps (music, MIDI or
    drawn melody line), mapped onto the style's melody range as settings.melody_source says
    (see requested_line).
    seed_motion: None (seed clips from the training data, chosen by `seed`) or (seed_frames, D)
    feature frames (see seed_from_motion). A take from a seed clip starts WARMUP_S after it:
    the clip (a training dance) and the model's hand-off from it are sampled but not part of the
    take (measured: with the clip in, the first 1.5 s of a take were up to 2.0x its 99th percentile
    of joint speed, modern; without the clip and 0.5 s after it 1.3x at most). A take from a
    seed motion (a continuation) begins with those frames (Motion.lead_in).
    beats: the music's core.beats.Beats (or beat times alone), s from the take's start, for
    settings.beat_sync: a melody-driven take is sampled as settings.beat_candidates candidates
    and the one on the beat kept as it goes (core.beatpick), then nudged onto the steps; a
    random one is re-timed (core.beatsync); with the downbeats known the steps follow the
    style's count.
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
    beatpick.check(st.beat_candidates, st.beat_pick_melody)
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
    # sampled: the seed, then (from a seed clip) the warm-up, then the take; the melody line held
    # at its first value and the beats shifted over what comes before the take
    lead = fresh_lead(model) if seed_motion is None else 0
    followed = None if target is None else np.concatenate([np.full(lead, target[0]), target])
    beats = beats_mod.as_beats(beats)
    if beats is not None and lead:
        beats = beats.shifted(-lead / model.fps)
    steps = phase = None
    if target is not None and _syncing(beats, st):
        # the steps in the style's count, chosen by its typical step (the take is nudged onto
        # them); weights with the beat-phase input are also told their phase
        steps = beatsync.target_beats(beats, None, style, step_s=model.step_interval.get(style, STEP_S))
        if model.beat_phase:
            phase = beatsync.phase_channels(steps[0], T + lead, model.fps)
    out = []
    draws = 1 + (REDRAWS if st.clean_start and lead and T > 3 * seam.SEAM_S * model.fps else 0)
    with blas.pinned(1):
        for i, k in enumerate(numbers):
            best, ratios, shown = None, [], i / len(numbers)
            for a in range(draws):
                # draw 0 is the take's stream as it always was; a redraw has its own
                rng = np.random.default_rng([seed, k] if a == 0 else [seed, k, a])
                X = _seeded_frames(model, style, T + lead, seed_motion, rng)
                joins, pick = [], None
                if target is None and st.keep_moving and style in model.still_z:
                    frames = _sample_moving(model, style, X, rng, st, lead, joins, f"take {k + 1}")
                elif steps is not None and st.beat_candidates > 1:
                    # candidates of the take, the one on the beat kept as it goes (core.beatpick)
                    K = int(st.beat_candidates)
                    pick = beatpick.BeatPick(model, beats.times, lead, K, target=followed, style=style,
                                             melody_weight=st.beat_pick_melody, beat_weight=st.beat_sync)
                    X = np.repeat(X, K, axis=0)         # every row is the take once sampled
                    frames = sample_frames(model, style, X, [followed] * K, [rng] + rng.spawn(K - 1), st,
                                           name=f"take {k + 1}", phases=None if phase is None else [phase] * K,
                                           pick=pick)
                else:
                    frames = sample_frames(model, style, X, None if target is None else [followed], [rng], st,
                                           name=f"take {k + 1}", phases=None if phase is None else [phase])
                for frac in frames:
                    shown = max(shown, (i + frac) / len(numbers))      # held while a take is redrawn
                    yield shown
                m = _motion(model, style, seed, k, X[0], target, st, beats, steps, lead, joins)
                if pick is not None:
                    m.info.update(beat_candidates=pick.candidates, beat_picks=len(pick.picks))
                if draws == 1:
                    best = m
                    break
                ratios.append(seam.seam_ratio(skeleton.fk(model.skel, m.local_rot, m.root_pos)[0], model.fps))
                if best is None or ratios[-1] < min(ratios[:-1]):
                    best = m
                if ratios[-1] <= seam.SEAM_BOUND:
                    break
            if ratios:
                best.info["seam_draws"] = [round(r, 3) for r in ratios]
                best.info["kept_draw"] = int(np.argmin(ratios))
            out.append(best)
    return out


REDRAWS = 3               # a fresh take whose start pops is drawn again at most this often (Settings.clean_start):
#                           the bundled model's hand-off from its seed clip bursts over the bound in 12-17 %
#                           of music-driven waltz and rumba takes (benchmarks/RESULTS_seams.md), and the
#                           bursts of different draws are nearly independent


STILL_WINDOW_S = 5.0      # a random take's melody level averaged over this long is its stillness
STILL_Z = -1.2            # calibrate.py's first level for the styles it helps: under the stillest 5 s of
#                           the training dances of waltz (-1.15) and salsa (-0.91), over rumba's (-1.60)
MAX_JOINS_PER_MIN = 4


def still_start(model, style, X, after, z=None, level=None):
    """X (T, D) normalised frames (or their control.melody_level) -> the first frame >= after at
    which the take's melody level, averaged over the STILL_WINDOW_S before it, is z (default: the
    weights' still_z of the style, else STILL_Z) style stds under the style's mean: where a random
    take has stood still for half that window. None if it never does."""
    st = model.melody_stats[style]
    z = model.still_z.get(style, STILL_Z) if z is None else z
    level = melody_level(model, X) if level is None else level
    W = int(round(STILL_WINDOW_S * model.fps))
    if len(level) < after + W:
        return None
    c = np.concatenate([[0.0], np.cumsum(level[after:])])
    mean = (c[W:] - c[:-W]) / W                     # mean[e]: frames after + e .. after + e + W - 1
    under = np.nonzero(mean < float(st["mean"]) + z * float(st["std"]))[0]
    return None if len(under) == 0 else after + int(under[0]) + W // 2


def _sample_moving(model, style, X, rng, st, lead, joins, name):
    """sample_frames for a random take that goes on as a fresh take (another seed clip, its frames
    from the end of its warm-up) where it stands still (still_start), from half way into the still
    window: the features are root deltas, so its path continues from where the take is, and
    _motion inertializes the pose at each join. Sampling stops at each join (checked every
    PROGRESS_EVERY frames), so a take with joins costs a warm-up and at most 2.5 s more per join.
    Measured: the network's state restarted on the take's own still frames does not get it going
    (docs/experiments.md). Fills X (1, T, D); joins gets the join frames. Yields fractions."""
    T = X.shape[1]
    S, W = model.seed_frames, int(round(STILL_WINDOW_S * model.fps))
    fresh = fresh_lead(model)
    after = max(lead, S) + S
    scan = after                     # windows ending before scan + W - 1 were checked: not still
    most = max(1, int(MAX_JOINS_PER_MIN * T / model.fps / 60.0))
    level = np.zeros(T)
    base, skip, buf = 0, 0, X        # buf's frames from `skip` on are X's from `base` on
    shown = 0.0
    while True:
        join, done = None, skip
        frames = sample_frames(model, style, buf, None, [rng], st, name=name)
        for frac in frames:
            n = int(round(frac * buf.shape[1])) + 1          # buf's frames filled, frame t included
            shown = max(shown, (base + n - skip) / T)
            yield shown
            if len(joins) < most and n > done:
                X[:, base + done - skip:base + n - skip] = buf[:, done:n]
                level[base + done - skip:base + n - skip] = melody_level(model, buf[0, done:n])
                done = n
                join = still_start(model, style, None, scan, level=level[:base + n - skip])
                if join is not None and join <= T - S:
                    frames.close()
                    break
                join = None
                scan = max(after, base + n - skip - W + 1)
        if join is None:                 # sampled to the end: the last frames checked too
            X[:, base + done - skip:] = buf[:, done:]
            level[base + done - skip:] = melody_level(model, buf[0, done:])
            join = still_start(model, style, None, scan, level=level) if len(joins) < most else None
            if join is None or join > T - S:
                return
        joins.append(join)
        base, skip = join, fresh
        buf = _seeded_frames(model, style, fresh + T - join, None, rng)
        after = scan = join + W


def fresh_lead(model):
    """Frames sampled before a fresh take's first frame: its seed clip and WARMUP_S after it."""
    return model.seed_frames + int(round(WARMUP_S * model.fps))


def _syncing(beats, st):
    """Beat Sync is on and has beats to sync to (core.beats.Beats or None)."""
    return beats is not None and st.beat_sync > 0 and len(beats.times) >= 2


def _seeded_frames(model, style, T, seed_motion, rng):
    """(1, T, D) normalised frames with the seed frames filled: the user's motion, or a training
    clip of the style drawn from the take's own stream (its first draw)."""
    S = model.seed_frames
    X = np.zeros((1, T, model.D), np.float32)
    if seed_motion is not None:
        X[:, :S] = (np.asarray(seed_motion, np.float32) - model.mean) / model.std
    else:
        clips = model.seed_clips(style)
        X[:, :S] = (clips[int(rng.integers(len(clips)))] - model.mean) / model.std
    return X


def _motion(model, style, seed, k, X, target, st, beats=None, steps=None, lead=0, joins=()):
    """Normalised frames (T, D) of take k -> Motion (decoded, jitter-filtered, seam inertialized, re-timed onto
    the beats (steps: a melody-driven take's, chosen before sampling), its first `lead` frames cut
    and its start put over the origin, kept on its style's stage (core.stage), feet locked,
    melody line measured). Non-finite frames (weights that blow up) are an error, never a file
    full of nan."""
    check_finite(model, X, f"take {k + 1}")
    feats = X.astype(np.float64) * model.std + model.mean
    rot, root, contacts = features.decode(model.skel, feats)
    if not (np.isfinite(rot).all() and np.isfinite(root).all()):
        raise WeightsError(f"{model.path}: the decoded take {k + 1} is not finite; these weights are not usable")
    contacts = (contacts > 0.5).astype(np.float64)
    info = {}
    if st.dejitter and style in model.jitter_share:
        rot, root, info["jitter_sigma"] = dejitter.dejitter(model.skel, rot, root, model.fps, model.seed_frames,
                                                            model.jitter_share[style])
    rot, root = seam.inertialize(rot, root, model.seed_frames, model.fps)     # no pop at the seed's end
    for at in joins:                                                           # nor where it went on afresh
        rot, root = seam.inertialize(rot, root, at, model.fps)
    if joins:
        info["fresh_from_s"] = [(at - lead) / model.fps for at in joins]
    beats = beats_mod.as_beats(beats)
    if _syncing(beats, st):
        # re-timed onto the beats: a melody-driven take (steps) only nudged, a random one by up to half a step
        pos = skeleton.fk(model.skel, rot, root)[0]
        rot, root, contacts, sync_info = beatsync.sync(rot, root, contacts, pos, model.fps, beats, st.beat_sync,
                                                       start_s=model.seed_frames / model.fps, style=style,
                                                       steps=steps)
        info.update(sync_info, beat_mode="re-timed" if steps is None else "nudged")
    if lead:
        rot, root, contacts = rot[lead:], root[lead:].copy(), contacts[lead:]
        root[:, [0, 2]] -= root[0, [0, 2]]
    if st.keep_on_stage:
        root = stage.keep_on_stage(root, model.fps, model.stage_radius.get(style))
    if st.foot_lock:        # after the re-timing and the stage: the feet are pinned where they end up
        info["pin_strength"] = model.pin_strength.get(style, 1.0)
        rot = footlock.lock_feet(model.skel, rot, root, contacts, pin=info["pin_strength"])
    line = melody_mod.motion_melody_line(model.skel, rot, root, model.fps)
    S = 0 if lead else model.seed_frames
    if target is not None and np.std(target[S:]) > 1e-9 and np.std(line[S:]) > 1e-9:
        info["melody_r"] = float(np.corrcoef(target[S:], line[S:])[0, 1])
    return Motion(model.skel, rot, root, contacts, model.fps, style, seed, k, line, target, info, lead_in=S)
