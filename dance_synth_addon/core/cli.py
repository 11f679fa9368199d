"""Command line of core (no Blender needed), shared with the Blender `-c dance_synth` command:

    python -m dance_synth_addon.core generate [--audio F | --midi F | --melody CSV] --style NAME
        --seconds S --seed N --takes K --out take.bvh [--json summary.json]
    python -m dance_synth_addon.core styles
"""
import argparse
import json
import os
import sys

import numpy as np

from . import audio, bvh, melody, midi, outputs as outs, synth, weights as wmod
from .errors import DanceSynthError


def add_generate_args(p):
    src = p.add_mutually_exclusive_group()
    src.add_argument("--audio", help="wav (stdlib) or mp3/ogg/flac (through Blender's aud)")
    src.add_argument("--midi", help="a Standard MIDI File")
    src.add_argument("--melody", help="CSV of time_seconds,value rows (a drawn curve)")
    p.add_argument("--style", required=True)
    p.add_argument("--seconds", type=float, help="default: the song's length (random dance: 20)")
    p.add_argument("--seed", type=int, default=0, help="0 .. 2**63-1; a take is a function of the seed and its number")
    p.add_argument("--takes", type=int, default=1)
    p.add_argument("--take", type=int, default=None,
                   help="regenerate only this take number of a --takes batch (the same dance, alone)")
    p.add_argument("--temperature", type=float, default=1.0)
    p.add_argument("--melody-follow", type=float, default=None,
                   help=f"melody control feedback gain (default {synth.CONTROL_GAIN:g}; 0 = the paper's open-loop trend signal)")
    p.add_argument("--no-foot-lock", action="store_true")
    p.add_argument("--free-travel", action="store_true",
                   help="let the dance travel beyond the floor area its style's dances use (core/stage.py)")
    p.add_argument("--as-sampled", action="store_true",
                   help="the takes as the model samples them: a random take that stands still stays so (default: "
                        "it goes on as a fresh take where the weights are calibrated for it, core/synth.py "
                        "still_start), and a take whose start pops is not drawn again (core/synth.py REDRAWS)")
    p.add_argument("--beat-sync", type=float, default=None,
                   help="0..1: put the dance's steps on the music's beats (default 1 with --audio or "
                        "--midi, else 0; with --melody it needs --tempo)")
    p.add_argument("--tempo", type=float, default=None, help="BPM of a steady beat grid for a --melody curve")
    p.add_argument("--weights", help="a weights file (default: the bundled one)")


def needed_seconds(args):
    """How much of a song the command reads: --seconds and one more, or None (all of it)."""
    return None if args.seconds is None else max(0.0, float(args.seconds)) + 1.0


def melody_from_args(args, fps):
    """-> (relative melody line at fps or None, source length in seconds or None). With --seconds,
    only that much of the song is decoded."""
    need = needed_seconds(args)
    if args.audio:
        y, sr = _samples(args)
        return melody.music_melody_line(y, sr, fps, onset=_onsets(args)[0]), len(y) / sr
    if args.midi:
        times, vel = midi.read_notes(args.midi)
        line = melody.notes_melody_line(times, vel, fps)
        return line, len(line) / fps
    if args.melody:
        t, v = melody.read_melody_csv(args.melody)
        n_all = max(2, int(np.ceil(t.max() * fps)) + 1)
        n = n_all if need is None else min(n_all, max(2, int(np.ceil(need * fps))))
        return melody.resample_curve(t, v, fps, n), n_all / fps
    return None, None


def _samples(args):
    """The --audio song decoded once per command (the melody line and the beats both read it)."""
    if getattr(args, "_samples", None) is None:
        args._samples = audio.load(args.audio, max_seconds=needed_seconds(args))
    return args._samples


def _onsets(args):
    """The --audio song's two onset envelopes (melody line, beats), from one spectrogram per command."""
    if getattr(args, "_onsets", None) is None:
        from . import beats
        args._onsets = beats.song_onsets(*_samples(args))
    return args._onsets


def input_paths(args):
    """Every file the command reads: no output may be one of them."""
    return [p for p in (args.audio, args.midi, args.melody, getattr(args, "weights", None)) if p] + \
        ([wmod.DEFAULT_PATH] if not getattr(args, "weights", None) else [])


def beats_from_args(args, length):
    """-> (core.beats.Beats or None, note for the user or None): the song's beats (audio: tracked;
    MIDI: its tempo map), or a --tempo grid."""
    from . import beats as beats_mod
    if args.audio:
        b = beats_mod.beat_track(*_samples(args), onset=_onsets(args)[1])
    elif args.midi:
        b = midi.read_beats(args.midi)
    elif args.tempo:
        b = beats_mod.grid(args.tempo, (length or args.seconds or 20.0) + 1.0)
    else:
        return None, None
    return b, b.note or None


def beat_sync_of_args(args):
    """--beat-sync, defaulting to 1 when there is music (audio, MIDI, or a --tempo grid), else 0."""
    if args.beat_sync is not None:
        if not 0.0 <= args.beat_sync <= 1.0:
            from .errors import InputError
            raise InputError(f"--beat-sync must be between 0 and 1, got {args.beat_sync}")
        return args.beat_sync
    return 1.0 if (args.audio or args.midi or args.tempo) else 0.0


def melody_source_of_args(args):
    """--audio/--midi lines are music (mapped by rank), a --melody CSV a drawn curve (synth.requested_line)."""
    return "music" if (args.audio or args.midi) else "curve"


def run_generate(args, log=print):
    model = synth.load_model(args.weights)
    line, length = melody_from_args(args, model.fps)
    seconds = args.seconds if args.seconds is not None else (length if length else 20.0)
    if line is not None:
        n = int(round(seconds * model.fps))
        line = melody.hold_to(line, n)
    sync = beat_sync_of_args(args)
    sync_beats = None
    if sync > 0:
        b, note = beats_from_args(args, length)
        if note:
            log(f"note: {note}")
        if b is not None and b.steady:
            sync_beats = b
        elif b is not None:
            log("note: no steady beat found; the dance is not re-timed to it")
    takes = synth.generate(args.style, seconds, seed=args.seed, takes=args.takes, take=args.take,
                           beats=sync_beats, beat_sync=sync,
                           temperature=args.temperature,
                           control_gain=args.melody_follow, melody=line, foot_lock=not args.no_foot_lock, model=model,
                           keep_on_stage=not args.free_travel, keep_moving=not args.as_sampled,
                           clean_start=not args.as_sampled, melody_source=melody_source_of_args(args))
    return model, takes


def out_paths(out, n, take=None):
    """The BVH paths: take.bvh for one take, take_1.bvh ... take_n.bvh for n takes, and take_N.bvh
    for take N regenerated alone (--take N), the name it has in its batch."""
    if not out:
        return []
    if n == 1 and take is None:
        return [out]
    root, ext = os.path.splitext(out)
    numbers = [take] if take is not None else range(1, n + 1)
    return [f"{root}_{k}{ext or '.bvh'}" for k in numbers]


def check_outputs(args, outputs, more_inputs=()):
    """Before any work: outputs [(what, path)] must not be inputs (the command's, and more_inputs),
    clash, or be unwritable."""
    outs.check(outputs, input_paths(args) + [p for p in more_inputs if p])


def summary(takes):
    return [{"name": m.name, "style": m.style, "seed": m.seed, "take": m.take + 1, "frames": m.frames,
             "fps": m.fps, "seconds": m.frames / m.fps, "melody_r": m.info.get("melody_r"),
             "beat_pattern": m.info.get("beat_pattern"), "beat_mode": m.info.get("beat_mode"),
             "beat_anchors": m.info.get("beat_anchors"), "beat_candidates": m.info.get("beat_candidates", 1),
             "fresh_from_s": m.info.get("fresh_from_s", []),
             "seam_draws": m.info.get("seam_draws", []), "kept_draw": m.info.get("kept_draw", 0),
             "contact_fraction": m.contacts.mean(axis=0).tolist(),
             "root_height_range": [float(m.root_pos[:, 1].min()), float(m.root_pos[:, 1].max())]}
            for m in takes]


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m dance_synth_addon.core", description="dance_synth without Blender")
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate", help="generate dance to BVH")
    add_generate_args(g)
    g.add_argument("--out", required=True, help="take.bvh (several takes: take_1.bvh ...)")
    g.add_argument("--json", help="write a summary JSON here")
    s = sub.add_parser("styles", help="list the styles of the weights")
    s.add_argument("--weights")
    args = ap.parse_args(argv)
    try:
        if args.cmd == "styles":
            print("\n".join(synth.load_model(args.weights).styles))
            return 0
        paths = out_paths(args.out, args.takes, args.take)
        check_outputs(args, [("--out", p) for p in paths] + [("--json", args.json)])
        model, takes = run_generate(args)
        for m, p in zip(takes, paths):
            bvh.write(p, m.skeleton, m.local_rot, m.root_pos, m.fps)
            r = m.info.get("melody_r")
            fresh, draws = m.info.get("fresh_from_s", []), m.info.get("seam_draws", [])
            print(f"wrote {p}: {m.frames} frames at {m.fps:g} fps" + (f", melody r = {r:.2f}" if r is not None else "")
                  + (", stood still, went on afresh at " + ", ".join(f"{t:.1f} s" for t in fresh) if fresh else "")
                  + (f", start popped, drawn again (draw {m.info['kept_draw'] + 1} of {len(draws)})"
                     if len(draws) > 1 else ""))
        if args.json:
            with outs.atomic_write(args.json, makedirs=True) as f:
                json.dump({"takes": summary(takes), "files": paths}, f, indent=1, allow_nan=False)
        return 0
    except DanceSynthError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
