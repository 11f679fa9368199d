"""Does the melody control work? Pearson r between the requested melody line and the generated
dance's melody line, for curves from validation dances, from music and from drawn shapes; and
random mode over 10 minutes (no NaN, root height and motion energy inside the data's range).

    python benchmarks/control.py [--weights PATH] [--takes 3]

Prints tables; asserts nothing. Validation curves (the held-out dances' own melody lines and the music
of their songs) need ../shared/data (skipped without it).
"""
import argparse
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from dance_synth_addon.core import audio, melody, synth, weights as W  # noqa: E402


def r_of(model, style, curve, takes, gain, noise_follow=None, seed=0, temperature=1.0, source="curve"):
    """(mean r, min r) over takes of the requested vs produced melody line, and the mean r of the
    curve itself (before its mapping onto the style) vs the produced line."""
    ms = synth.generate(style, len(curve) / model.fps, seed=seed, takes=takes, melody=curve, model=model,
                        temperature=temperature, control_gain=gain, noise_follow=noise_follow, melody_source=source)
    rs = [np.corrcoef(m.requested[m.lead_in:], m.melody[m.lead_in:])[0, 1] for m in ms]
    raw = [np.corrcoef(curve[m.lead_in:len(m.melody)], m.melody[m.lead_in:])[0, 1] for m in ms]
    return float(np.mean(rs)), float(np.min(rs)), float(np.mean(raw))


def r_row(model, style, curve, takes, variants, source="curve"):
    """(mean r, min r) per (label, gain, noise follow) variant, flattened; then the default gain's
    r against the unmapped curve."""
    out, raw = (), np.nan
    for _, g, nf in variants:
        mean, low, r_raw = r_of(model, style, curve, takes, g, nf, source=source)
        out += (mean, low)
        if g == synth.CONTROL_GAIN and nf is None:
            raw = r_raw
    return out + (raw,)


def variants_of(gains):
    """Columns: each gain; the default gain also without the sampling-spread feedback (ablation)."""
    out = []
    for g in gains:
        if g == synth.CONTROL_GAIN:
            out.append((f"gain {g:g}, spread fixed", g, 0.0))
        out.append((f"gain {g:g}", g, None))
    return out


def shapes(n, fps):
    t = np.arange(n) / fps
    return {
        "ramp up": np.linspace(0, 1, n),
        "ramp down": np.linspace(1, 0, n),
        "pulses (1 per 4 s)": melody.preset_curve("PULSES", n, fps, 60.0),
        "steps (4 s)": (np.floor(t / 4.0) % 2).astype(float),
        "random walk": melody.preset_curve("RANDOM_WALK", n, fps, seed=3),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default=W.DEFAULT_PATH)
    ap.add_argument("--takes", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--random-minutes", type=float, default=10.0)
    ap.add_argument("--random-takes", type=int, default=4)
    ap.add_argument("--gains", default=f"0,{synth.CONTROL_GAIN:g}",
                    help="control feedback gains to compare (0 = the paper's open-loop trend signal)")
    a = ap.parse_args()
    variants = variants_of([float(g) for g in a.gains.split(",")])
    model = synth.Model(a.weights)
    fps = model.fps
    n = int(a.seconds * fps)
    t_start = time.time()
    rows = []
    for name, c in shapes(n, fps).items():
        for style in model.styles:
            rows.append(("drawn", name, style) + r_row(model, style, c, a.takes, variants))
    y, sr = audio.load(os.path.join(ROOT, "examples", "example_song.wav"))
    music = melody.music_melody_line(y, sr, fps)
    for style in model.styles:
        rows.append(("music", "example song", style) + r_row(model, style, music, a.takes, variants, "music"))
    try:
        from training import data as D
        _, seqs, _ = D.load_dataset(fps, log=lambda *_: None)
        for d in [d for d in seqs if d["valid"] and not d["mirrored"]]:
            line = d["melody"][:n].astype(np.float64)
            if len(line) > 3 * model.seed_frames:
                rows.append(("validation dance", d["name"], d["style"]) + r_row(model, d["style"], line, a.takes, variants))
        # the validation dances' own songs (held out like the dances), from where the dance starts
        for _, folder, y in D.tang_songs(seqs, valid=True):
            line = melody.music_melody_line(y[:int(a.seconds * 22050)], 22050, fps)
            for style in model.styles:
                rows.append(("music", f"{folder} song", style) + r_row(model, style, line, a.takes, variants, "music"))
    except Exception as e:  # noqa: BLE001 - the data folder is optional here
        print(f"(validation curves skipped: {e})")
    print(f"melody consistency: Pearson r(requested, generated melody line), {a.seconds:g} s, {a.takes} takes each, "
          "over the take (a continuation's seed frames excluded)\n")
    print("gain 0 is the paper's open-loop trend signal; a gain > 0 closes the loop on the take's own level (the error plus its leaky integral) "
          "and sets the sampling spread from the same error (core.control.ControlLoop); 'spread fixed' is that gain with "
          "the level feedback only\n")
    print("music lines map onto the style by distribution (melody.match_to_style), drawn and held-out lines "
          "linearly (fit_to_style); the last column is r against the curve before that mapping (the onset line itself "
          "for music), at the default gain\n")
    head = " | ".join(f"{label}: mean r | min r" for label, _, _ in variants)
    print(f"| curve kind | curve | style | {head} | unmapped curve: mean r |")
    print("|---|---|---|" + "---|---|" * len(variants) + "---|")
    kinds = ("drawn", "music", "validation dance")
    rows.sort(key=lambda r: kinds.index(r[0]))          # stable: songs after the example song
    for kind, name, style, *rs in rows:
        print(f"| {kind} | {name} | {style} | " + " | ".join(f"{v:.2f}" for v in rs) + " |")
    for kind in kinds:
        sel = [r[3:] for r in rows if r[0] == kind]
        if sel:
            cells = " | ".join(f"**{np.mean([x[2 * i] for x in sel]):.3f}** | {np.min([x[2 * i + 1] for x in sel]):.2f}"
                               for i in range(len(variants)))      # 3 decimals: the target is a threshold
            print(f"| **{kind}: mean over rows** | | | {cells} | {np.mean([x[-1] for x in sel]):.3f} |")
    # random mode: no collapse over long runs (several takes: a single one is one chaotic draw)
    print(f"\nrandom mode, {a.random_minutes:g} minutes per style, {a.random_takes} takes (seed 5); per-minute "
          "means of the melody line, over all takes:\n")
    print("| style | NaN | root height min..max (m) | melody line mean (data mean) | lowest minute | highest minute "
          "| last minute / first minute, range over takes |")
    print("|---|---|---|---|---|---|---|")
    secs = a.random_minutes * 60
    k = int(60 * fps)
    for style in model.styles:
        ms = synth.generate(style, secs, seed=5, takes=a.random_takes, model=model)
        nan = not all(np.all(np.isfinite(m.local_rot)) and np.all(np.isfinite(m.root_pos)) for m in ms)
        h = np.concatenate([m.root_pos[:, 1] for m in ms])
        per_min = np.stack([m.melody[:len(m.melody) // k * k].reshape(-1, k).mean(1) for m in ms])
        ratio = per_min[:, -1] / np.maximum(per_min[:, 0], 1e-9)
        print(f"| {style} | {nan} | {h.min():.2f}..{h.max():.2f} | {per_min.mean():.2f} "
              f"({model.melody_stats[style]['mean']:.2f}) | {per_min.min():.2f} | {per_min.max():.2f} "
              f"| {ratio.min():.2f}..{ratio.max():.2f} |")
    print(f"\nwall time {time.time() - t_start:.0f} s")


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from report import results
    with results("RESULTS_control.md", "Melody control", "python benchmarks/control.py " + " ".join(sys.argv[1:])):
        main()
