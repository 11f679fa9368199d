"""Calibrate a weights file's sampling per style from the training dances and write it into its
meta: sampling.stage_radius (core/stage.py), how far a take's hips may go from its start, the
90th percentile over the style's training dances of how far their hips get in 30 s;
sampling.jitter_share (core/dejitter.py), the median over them of the share of joint-velocity
power at 7-15 Hz; sampling.step_interval, their median motion-beat interval (core/beatsync.py);
and the seed clips takes start from (tensors seeds, seed_styles): of SEED_CANDIDATES windows of
the style's training dances, the SEEDS_PER_STYLE this weights file's model continues most smoothly
(the largest seam, evaluate.seam_ratio, over SCREEN_TAKES random and SCREEN_TAKES melody-driven
fresh SCREEN_S takes from each: the clip and the warm-up after it are not shown, so this judges
how the shown take starts), as that depends on the clip and the model together; then
sampling.pin_strength (core/footlock.py), how much of a contact foot's own glide the foot lock
takes out: of PIN_GRID, the one whose takes (PIN_SEEDS, random and driven by training dances'
melody lines) are nearest the style's training dances in FID_k, among those that leave the feet
sliding no more than the training dances' feet do, if it is at least 10 % nearer than the full pin;
and sampling.still_z (core/synth.py), for the styles whose random takes, continued afresh where
they stand still (at the stillest level of KEEP_MOVING_Z that does it), come at least 10 % nearer the
training dances in mean FID_k; and sampling.reread_temperature (core/sampling.py reread), for the
styles whose takes (random and driven by training dances' melody lines), sampled with each frame's
features re-derived from its rotations at a temperature of REREAD_GRID, come at least 10 % nearer
the training dances in mean FID_k (the nearest such temperature). Validation dances are not read: they stay the
unit of the benchmarks, and the pin seeds are not the benchmarks' seeds.

    python training/calibrate.py [WEIGHTS] [--data-dir DIR] [--dry-run] [--seed-candidates 32]
                                 [--screen-seconds 30]      # about 35 minutes on the bundled weights
    python training/calibrate.py [WEIGHTS] --pin-only       # the pin strengths alone, about 2 minutes
    python training/calibrate.py [WEIGHTS] --keep-moving-only    # still_z alone, about 4 minutes
    python training/calibrate.py [WEIGHTS] --reread-only     # reread_temperature alone, about 8 minutes
    python training/calibrate.py [WEIGHTS] --stage-only      # the stage radii alone, seconds
"""
import argparse
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from dance_synth_addon.core import beatsync, dejitter, features, footlock, melody, model as model_mod, skeleton, stage, synth, weights as wmod  # noqa: E402
from training import data as data_mod, evaluate  # noqa: E402

STAGE_PERCENTILE = 90
SEEDS_PER_STYLE = 8
SEED_CANDIDATES = 32
SCREEN_TAKES = 3
SCREEN_S = 30.0              # as long as the benchmark's takes: the seam's unit is the take's own p99
PIN_GRID = (0.5, 0.7, 0.85, 1.0)
PIN_SEEDS = tuple(range(100, 108))   # the benchmarks take seeds 0-7
PIN_S = 30.0
PIN_GAIN = 0.9               # a weaker pin is kept only if its FID_k is at most 0.9 of the full pin's


def seed_clips(seqs, styles, frames, rng, model=None, candidates=SEED_CANDIDATES, screen_s=SCREEN_S):
    """SEEDS_PER_STYLE windows of `frames` of each style's training dances -> (clips (n, frames, D)
    float32, style ids (n,)): drawn at random, or with a core model the smoothest hand-offs of
    `candidates` (screening takes of screen_s)."""
    clips, ids = [], []
    for si, st in enumerate(styles):
        cand = [d for d in seqs if d["style"] == st and not d["valid"] and len(d["features"]) > frames + 1]
        if not cand:
            continue
        wins = []
        for _ in range(max(candidates, SEEDS_PER_STYLE) if model is not None else SEEDS_PER_STYLE):
            d = cand[int(rng.integers(len(cand)))]
            s = int(rng.integers(0, len(d["features"]) - frames))
            wins.append((np.asarray(d["features"][s:s + frames], np.float32), d, s))
        if model is not None:
            worst = [_worst_seam(model, st, w, d, s, k, screen_s) for k, (w, d, s) in enumerate(wins)]
            keep = np.argsort(worst)[:SEEDS_PER_STYLE]
            print(f"  {st}: worst seam of the kept clips {np.round(np.sort(worst)[:SEEDS_PER_STYLE], 2).tolist()}, "
                  f"of all {np.median(worst):.2f} median", flush=True)
            wins = [wins[k] for k in keep]
        clips += [w for w, _, _ in wins]
        ids += [si] * len(wins)
    return np.stack(clips).astype(np.float32), np.asarray(ids, dtype=np.int64)


def _worst_seam(model, style, clip, d, start, k, seconds):
    """The largest seam of fresh screening takes from one clip (the model's only clip of the style
    while they run): random, and driven by the clip's own dance's melody line from where the take
    starts, after the clip and the warm-up."""
    n = int(seconds * model.fps)
    line = melody.mirror_to(np.asarray(d["melody"], np.float64)[start + synth.fresh_lead(model):], n)
    seeds, ids = model.seeds, model.seed_styles
    model.seeds, model.seed_styles = clip[None], np.array([model.style_index(style)])
    try:
        out = []
        for j in range(SCREEN_TAKES):
            for drive in (None, line):
                m = synth.generate(style, seconds, seed=1000 * k + j, model=model, melody=drive, clean_start=False)[0]
                out.append(evaluate.seam_ratio(skeleton.fk(model.skel, m.local_rot, m.root_pos)[0], model.fps))
    finally:
        model.seeds, model.seed_styles = seeds, ids
    return max(out)


def stage_radii(skel, seqs, styles, fps):
    """{style: m}: STAGE_PERCENTILE over the style's training dances of how far their hips get
    from where a 30 s stretch starts (stage.farthest: what a take's travel measures)."""
    out = {}
    for style in styles:
        ds = data_mod.dances(seqs, style, valid=False)
        if ds:
            out[style] = float(np.percentile([stage.farthest(features.decode(skel, d["features"])[1][:, [0, 2]], fps)
                                              for d in ds], STAGE_PERCENTILE))
    return out


def jitter_shares(skel, seqs, styles, fps):
    """{style: share}: the median over the style's training dances of dejitter.jitter_share."""
    out = {}
    for style in styles:
        ds = data_mod.dances(seqs, style, valid=False)
        if ds:
            out[style] = float(np.median([dejitter.jitter_share(evaluate.decode_fk(skel, d["features"])[0], fps)
                                          for d in ds]))
    return out


def step_intervals(skel, seqs, styles, fps):
    """{style: s}: the median over the style's training dances of their median motion-beat interval
    (core.beatsync.motion_beats), the step rate synthesis picks the music's count by before a take
    exists (weights with the beat-phase input)."""
    out = {}
    for style in styles:
        ds = data_mod.dances(seqs, style, valid=False)
        iv = [np.median(np.diff(b)) for d in ds
              for b in [beatsync.motion_beats(evaluate.decode_fk(skel, d["features"])[0], fps)] if len(b) > 2]
        if iv:
            out[style] = float(np.median(iv))
    return out


def choose_pin(scores):
    """{strength: (FID_k, skating over the real dances')} -> the strength: the lowest FID_k of those
    whose feet slide no more than the real dances' (the full pin, the largest, if none), kept only if
    it is within PIN_GAIN of the full pin's FID_k: a gliding foot only where it clearly helps
    (salsa's training takes were 3 % nearer at 0.5, its validation dances 14 % further at 0.7)."""
    full = max(scores)
    ok = [a for a in scores if scores[a][1] <= 1.0] or [full]
    best = min(ok, key=lambda a: scores[a][0])
    return float(best if scores[best][0] <= PIN_GAIN * scores[full][0] else full)


def pin_strengths(model, seqs, styles, grid=PIN_GRID, seeds=PIN_SEEDS, seconds=PIN_S, log=print):
    """{style: strength} of grid (see the module's docstring; each strength's median FID_k and
    foot skating over the training dances' are logged). Each take is sampled once with the lock
    off and locked at every strength (the lock is the last step of a take)."""
    out, scores = {}, {}
    fps, skel = model.fps, model.skel
    T = int(round(seconds * fps))
    for style in styles:
        train = data_mod.dances(seqs, style, valid=False)
        if not train or model.seed_clips(style) is None:
            continue
        real = [evaluate.decode_fk(skel, d["features"]) for d in train]
        ref = np.array([k for p, _ in real for k in evaluate.kinetic_windows(p, fps)])
        real_skate = float(np.mean([evaluate.skating(skel, p, g, fps) for p, g in real]))
        if len(ref) < 2 or real_skate <= 0:
            continue
        takes = []
        for seed in seeds:
            line = melody.mirror_to(train[seed % len(train)]["melody"], T)
            for drive in (None, line):
                takes.append(synth.generate(style, seconds, seed=seed, model=model, melody=drive, foot_lock=False)[0])
        scores[style] = {}
        for a in grid:
            fid, skate = [], []
            for m in takes:
                pos, grot = skeleton.fk(skel, footlock.lock_feet(skel, m.local_rot, m.root_pos, m.contacts, pin=a),
                                        m.root_pos)
                fid.append(evaluate.frechet(np.array(evaluate.kinetic_windows(pos[m.lead_in:], fps)), ref))
                skate.append(evaluate.skating(skel, pos, grot, fps))
            scores[style][a] = (float(np.median(fid)), float(np.mean(skate)) / real_skate)
        out[style] = choose_pin(scores[style])
        log(f"  {style}: pin {out[style]:g}; " + ", ".join(f"{a:g}: FID_k {f:.2f}, skating {k:.2f}x"
                                                          for a, (f, k) in scores[style].items()))
    return out


KEEP_MOVING_GAIN = 0.9       # continued afresh only where it takes the mean FID_k to this share or less
KEEP_MOVING_Z = (synth.STILL_Z, -0.9)   # the levels tried, stillest first, in style stds under the mean:
#                                         at -1.2 a style as spread as modern (std 0.9x its mean) never joins


def choose_level(fid, grid):
    """fid: {None (as sampled) or z: mean FID_k} -> the first z of `grid` (stillest first: the fewest
    joins) whose mean FID_k is at most KEEP_MOVING_GAIN of the takes' as sampled, or None."""
    passing = [z for z in grid if fid[z] <= KEEP_MOVING_GAIN * fid[None]]
    return float(passing[0]) if passing else None


def _fid_by_setting(model, attr, style, settings, takes, ref):
    """{setting: the mean FID_k against ref of the Motions takes() makes} with the model's per-style
    map `attr` holding each of settings for the style (None: the style left out); restored after."""
    saved = dict(getattr(model, attr))
    fid = {}
    try:
        for v in settings:
            setattr(model, attr, {k: x for k, x in saved.items() if k != style} if v is None else dict(saved, **{style: v}))
            fid[v] = float(np.mean([evaluate.frechet(np.array(evaluate.kinetic_windows(
                skeleton.fk(model.skel, m.local_rot, m.root_pos)[0][m.lead_in:], model.fps)), ref) for m in takes()]))
    finally:
        setattr(model, attr, saved)
    return fid


def keep_moving_levels(model, seqs, styles, seeds=PIN_SEEDS, seconds=PIN_S, grid=KEEP_MOVING_Z, log=print):
    """{style: z} for the styles whose random takes (seeds, seconds), continued afresh where their
    5 s level falls z style stds under the mean, are nearer the style's training dances than without:
    the mean FID_k over the seeds (a standing take is an outlier, which a median hides) at most
    KEEP_MOVING_GAIN of the takes' as sampled; of the levels in `grid` that pass, the stillest."""
    out = {}
    for style in styles:
        train = data_mod.dances(seqs, style, valid=False)
        if not train or model.seed_clips(style) is None:
            continue
        fid = _fid_by_setting(model, "still_z", style, (None,) + tuple(grid),
                              lambda: (synth.generate(style, seconds, seed=seed, model=model)[0] for seed in seeds),
                              evaluate.dances_kinetic_windows(model.skel, train, model.fps))
        z = choose_level(fid, grid)
        if z is not None:
            out[style] = z
        log(f"  {style}: {'as sampled' if z is None else 'keeps moving under z = %g' % z}; mean FID_k "
            f"as sampled {fid[None]:.2f}, " + ", ".join(f"continued afresh under {z:g}: {fid[z]:.2f}" for z in grid))
    return out


REREAD_GRID = (0.4, 0.5, 0.6)   # temperatures tried: at 1.0 re-read takes run away (energy 4-11x the data's)


def reread_temperatures(model, seqs, styles, seeds=PIN_SEEDS, seconds=PIN_S, grid=REREAD_GRID, log=print):
    """{style: temperature} for the styles whose takes (seeds, seconds; random and driven by their
    training dances' melody lines), re-read at that temperature, have a mean FID_k against the
    style's training dances at most KEEP_MOVING_GAIN of the takes' as drawn: of `grid`, the nearest."""
    out = {}
    T = int(seconds * model.fps)
    for style in styles:
        train = data_mod.dances(seqs, style, valid=False)
        if not train or model.seed_clips(style) is None:
            continue

        def takes():
            for seed in seeds:
                for drive in (None, melody.mirror_to(train[seed % len(train)]["melody"], T)):
                    yield synth.generate(style, seconds, seed=seed, model=model, melody=drive)[0]
        fid = _fid_by_setting(model, "reread_temperature", style, (None,) + tuple(grid), takes,
                              evaluate.dances_kinetic_windows(model.skel, train, model.fps))
        best = min(grid, key=lambda t: fid[t])
        if fid[best] <= KEEP_MOVING_GAIN * fid[None]:
            out[style] = float(best)
        log(f"  {style}: {'re-read at %g' % best if style in out else 'as drawn'}; mean FID_k as drawn "
            f"{fid[None]:.2f}, " + ", ".join(f"re-read at {t:g}: {fid[t]:.2f}" for t in grid))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("weights", nargs="?", default=wmod.DEFAULT_PATH)
    ap.add_argument("--data-dir", default=data_mod.DATA_DIR)
    ap.add_argument("--dry-run", action="store_true", help="print what it finds, do not rewrite the file")
    ap.add_argument("--seed-candidates", type=int, default=SEED_CANDIDATES)
    ap.add_argument("--screen-seconds", type=float, default=SCREEN_S)
    one = ap.add_mutually_exclusive_group()
    one.add_argument("--pin-only", action="store_true", help="calibrate the pin strengths alone, keeping the rest")
    one.add_argument("--keep-moving-only", action="store_true",
                     help="calibrate which styles' still random takes go on afresh, keeping the rest")
    one.add_argument("--reread-only", action="store_true",
                     help="calibrate which styles' takes re-read their frames' features, keeping the rest")
    one.add_argument("--stage-only", action="store_true", help="calibrate the stage radii alone, keeping the rest")
    ap.add_argument("--pin-seconds", type=float, default=PIN_S)
    a = ap.parse_args(argv)
    tensors, meta = wmod.load(a.weights)
    skel, seqs, _ = data_mod.load_dataset(meta["fps"], a.data_dir, log=lambda *_: None)
    if a.pin_only or a.keep_moving_only or a.reread_only or a.stage_only:   # one part alone, the rest kept
        part, key = (_pins, "pin_strength") if a.pin_only else (_keep_moving, "still_z") if a.keep_moving_only \
            else (_reread, "reread_temperature") if a.reread_only \
            else (lambda _t, m, s, _sec: _stage(skel, m, s), "stage_radius")
        found = part(tensors, meta, seqs, a.pin_seconds)
        if not a.dry_run:
            wmod.save(a.weights, tensors, meta)
            print(f"wrote sampling.{key} into {a.weights}")
        return found
    radii = _stage(skel, meta, seqs)
    shares = jitter_shares(skel, seqs, meta["styles"], meta["fps"])
    print("jitter share (7-15 Hz): " + ", ".join(f"{k} {v:.4f}" for k, v in shares.items()))
    steps = step_intervals(skel, seqs, meta["styles"], meta["fps"])
    print("step interval (s): " + ", ".join(f"{k} {v:.2f}" for k, v in steps.items()))
    meta["sampling"] = dict(meta["sampling"], jitter_share=shares, step_interval=steps)
    model = model_mod.Model(loaded=(tensors, meta))
    seeds, ids = seed_clips(seqs, meta["styles"], model.seed_frames, np.random.default_rng(0), model,
                            a.seed_candidates, a.screen_seconds)
    print(f"seed clips: {len(seeds)}, per style the smoothest hand-offs of {a.seed_candidates}")
    tensors = dict(tensors, seeds=seeds, seed_styles=ids)
    _pins(tensors, meta, seqs, a.pin_seconds)
    _keep_moving(tensors, meta, seqs, a.pin_seconds)
    _reread(tensors, meta, seqs, a.pin_seconds)
    if not a.dry_run:
        wmod.save(a.weights, tensors, meta)
        print(f"wrote sampling.stage_radius, jitter_share, step_interval, pin_strength, still_z, reread_temperature "
              f"and the seed clips "
              f"into {a.weights}")
    return radii, shares


def _stage(skel, meta, seqs):
    """Stage radii of meta's styles, put into meta's sampling."""
    radii = stage_radii(skel, seqs, meta["styles"], meta["fps"])
    print("stage radius (m): " + ", ".join(f"{k} {v:.2f}" for k, v in radii.items()))
    meta["sampling"] = dict(meta.get("sampling", {}), stage_radius=radii)
    return radii


def _pins(tensors, meta, seqs, seconds=PIN_S):
    """Pin strengths of the model (tensors, meta), put into meta's sampling."""
    model = model_mod.Model(loaded=(tensors, meta))
    print("pin strength (of " + ", ".join(f"{g:g}" for g in PIN_GRID) + "):")
    pins = pin_strengths(model, seqs, meta["styles"], seconds=seconds)
    meta["sampling"] = dict(meta.get("sampling", {}), pin_strength=pins)
    return pins


def _keep_moving(tensors, meta, seqs, seconds=PIN_S):
    """The styles whose still random takes go on afresh (with the pins already in meta), put into
    meta's sampling as their still level."""
    model = model_mod.Model(loaded=(tensors, meta))
    print("keep moving (random takes continued afresh where they stand still):")
    levels = keep_moving_levels(model, seqs, meta["styles"], seconds=seconds)
    meta["sampling"] = dict(meta.get("sampling", {}), still_z=levels)
    return levels


def _reread(tensors, meta, seqs, seconds=PIN_S):
    """The styles whose takes re-read their frames' features (with the rest of meta's sampling as
    it is), put into meta's sampling with their temperature."""
    model = model_mod.Model(loaded=(tensors, meta))
    print("re-read (each frame's features re-derived from its rotations while sampling):")
    temps = reread_temperatures(model, seqs, meta["styles"], seconds=seconds)
    meta["sampling"] = dict(meta.get("sampling", {}), reread_temperature=temps)
    return temps


if __name__ == "__main__":
    main()
