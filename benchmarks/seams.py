"""The seam target over enough takes: per style and mode, the share of takes whose first 1.5 s
move some joint faster than 1.5x the take's 99th percentile of joint speed (core.seam.seam_ratio),
with the worst takes named (seed, joint, time). The target is a bound on every take, and 8 takes
(quality_styles' table) show a row's maximum only as well as 8 draws can: over 64 seeds the
music-mode rows hold several times the takes over the bound that seeds 0-7 show. Beside the takes
as shipped (Clean Start on: a take whose start pops is drawn again, core.synth.REDRAWS), the
model's own first draws: how often its hand-off bursts, and the extra sampling that costs.

Takes as in quality_styles: 30 s, generate() defaults, music mode from the validation dance's song
(or its own line for the CMU styles). Two seed ranges, 0.. and 100.., so a change judged here is
judged on takes it was not tuned on.

    python benchmarks/seams.py [--seeds 32] [--weights W] [--out benchmarks/RESULTS_seams.md] [--plot docs/clean_start.png]
"""
import argparse
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import quality_styles as Q  # noqa: E402
from dance_synth_addon.core import blas, seam, skeleton, synth  # noqa: E402
from training import data as data_mod  # noqa: E402

BOUND = seam.SEAM_BOUND
SEED_RANGES = (0, 100)
WORST = 3


def seam_of(skel, pos, fps, first_s=Q.SEAM_S):
    """(ratio, joint name, time s) of the fastest joint in the first `first_s` over the take's p99
    (the ratio is core.seam.seam_ratio's)."""
    sp = seam.joint_speeds(pos, fps)                                   # (T-1, J)
    n = int(first_s * fps)
    t, j = np.unravel_index(int(np.argmax(sp[:n])), sp[:n].shape)
    return seam.seam_ratio(pos, fps, first_s), skel.names[j], (t + 1) / fps


def measure(model, seqs, songs, seeds, seconds=Q.SECONDS, log=print):
    """seqs: the dataset's dances, songs: Q.validation_songs of them -> [(style, mode, [(seed, ratio,
    joint, time, first draw's ratio, draws)])] for each style with validation dances."""
    fps, skel = model.fps, model.skel
    T = int(seconds * fps)
    out = []
    for style in model.styles:
        val = data_mod.dances(seqs, style, valid=True)
        if not val:
            continue
        for mode in ("random", "music"):
            rows = []
            for base in SEED_RANGES:
                for i in range(seeds):
                    line, src = Q.music_request(val[i % len(val)], songs, T) if mode == "music" else (None, "curve")
                    m = synth.generate(style, seconds, seed=base + i, model=model, melody=line, melody_source=src)[0]
                    pos = skeleton.fk(skel, m.local_rot, m.root_pos)[0]
                    draws = m.info["seam_draws"]
                    rows.append((base + i, *seam_of(skel, pos, fps), draws[0], len(draws)))
            out.append((style, mode, rows))
            log(f"{style} {mode} done")
    return out


def table(results, seeds):
    lines = [f"| style | mode | takes | over {BOUND:g}x p99 (seeds {SEED_RANGES[0]}.. / {SEED_RANGES[1]}..) "
             "| median | p90 | max | worst takes (seed: ratio, joint, s into the take) "
             f"| first draws over {BOUND:g}x (max) | draws per take |", "|---|---|---|---|---|---|---|---|---|---|"]
    for style, mode, rows in results:
        r = np.array([x[1] for x in rows])
        first = np.array([x[4] for x in rows])
        split = [int(np.sum(r[k * seeds:(k + 1) * seeds] > BOUND)) for k in range(len(SEED_RANGES))]
        worst = sorted(rows, key=lambda x: -x[1])[:WORST]
        lines.append(f"| {style} | {mode} | {len(r)} | {int(np.sum(r > BOUND))} ({100 * np.mean(r > BOUND):.0f} %; "
                     f"{' / '.join(map(str, split))}) | {np.median(r):.2f} | {np.percentile(r, 90):.2f} | {r.max():.2f} | "
                     + "; ".join(f"{s}: {v:.2f}, {j}, {t:.2f}" for s, v, j, t, _, _ in worst)
                     + f" | {int(np.sum(first > BOUND))} ({first.max():.2f}) | {np.mean([x[5] for x in rows]):.2f} |")
    return lines


def plot(model, seqs, songs, results, path, rows=(("waltz", "music"), ("rumba", "music"))):
    """The take whose first draw popped most in each of `rows`: its fastest joint over the take's
    p99 through the first 6 s, the first draw (as sampled) against the draw Clean Start kept."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fps, skel = model.fps, model.skel
    T = int(Q.SECONDS * fps)
    fig, axes = plt.subplots(len(rows), 1, figsize=(11, 2.6 * len(rows)), sharex=True)
    for ax, (style, mode) in zip(np.atleast_1d(axes), rows):
        found = [r for st, md, r in results if (st, md) == (style, mode)]
        if not found:
            continue
        seed = max(found[0], key=lambda x: x[4])[0]
        val = data_mod.dances(seqs, style, valid=True)
        line, src = Q.music_request(val[(seed % 100) % len(val)], songs, T) if mode == "music" else (None, "curve")
        for clean, label in ((False, "first draw (as sampled)"), (True, "the draw Clean Start kept")):
            m = synth.generate(style, Q.SECONDS, seed=seed, model=model, melody=line, melody_source=src,
                               clean_start=clean)[0]
            pos = skeleton.fk(skel, m.local_rot, m.root_pos)[0]
            v = seam.joint_speeds(pos, fps).max(1)
            k = int(Q.SEAM_S * fps)
            n = int(6 * fps)
            ax.plot(np.arange(1, n + 1) / fps, v[:n] / np.percentile(v[k:], 99), label=label)
        ax.axhline(BOUND, color="k", ls="--", lw=0.8)
        ax.axvline(Q.SEAM_S, color="gray", lw=0.8)
        ax.set_ylabel("fastest joint / p99")
        ax.set_title(f"{style}, {mode}, seed {seed}: the first {Q.SEAM_S:g} s against the bound {BOUND:g}", fontsize=9)
        ax.legend(loc="upper right", fontsize=7)
    np.atleast_1d(axes)[-1].set_xlabel("seconds into the take")
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=32, help="takes per seed range")
    ap.add_argument("--weights", help="a weights file to judge instead of the bundled one")
    ap.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "RESULTS_seams.md"))
    ap.add_argument("--plot", default=os.path.join(ROOT, "docs", "clean_start.png"), help="'' for none")
    args = ap.parse_args()
    model = synth.load_model(args.weights)
    _, seqs, _ = data_mod.load_dataset(model.fps, log=lambda *_: None)
    songs = Q.validation_songs(seqs, model.fps)
    res = measure(model, seqs, songs, args.seeds)
    if args.plot:
        plot(model, seqs, songs, res, args.plot)
    text = "\n".join([f"# Seams: measured by `python benchmarks/seams.py --seeds {args.seeds}`", "",
                      __doc__.split("\n\n")[0].replace("\n", " ") + f" OpenBLAS kernels {blas.core_name()}.", ""]
                     + table(res, args.seeds)) + "\n"
    print(text)
    with open(args.out, "w") as f:
        f.write(text)


if __name__ == "__main__":
    main()
