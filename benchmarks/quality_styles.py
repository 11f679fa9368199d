"""Quality per style, each against its own validation dances (never pooled), in random and music
mode: FID_k (AIST++ kinetic features of 5 s windows, hop 1 s, against the style's training dances)
as a ratio to the validation dances' own FID_k (x1 = as real as unseen real dances; the unit rests on
1-3 validation dances, so beside it the same ratio for real training dances held out in groups of a
take's window count and scored against the others shows how far real dances spread), foot skating
and the supporting foot's slide (the lower foot's ball, at any height: the skating measure misses
a foot held just over its threshold) as ratios to the validation dances', the seam (fastest joint
in the first 1.5 s over the take's 99th percentile), frames with a foot more than 1 cm below the
floor, still windows (5 s windows whose horizontal kinetic energy, summed over the joints, is
under a quarter of the style's training windows' mean: a take standing or swaying in place), the energy (the same sum) in a take's first and last 10 s over the training windows' mean (a take that fades), and travel (farthest from the start within 30 s) beside the validation dances' (the median over
their 30 s stretches, every 5 s) and the range over every 30 s stretch of all the style's real
dances (training ones too: one or two validation dances are not a range; a take is one stretch,
and the farthest over a 3-minute dance's stretches is more than one stretch goes; modern and
salsa dances are 4-21 s long, so theirs is a lower bound for 30 s), and jitter (the
share of joint-velocity power at 7-15 Hz, core.dejitter) as a ratio to the validation dances', and
snaps: frames in which some bone's direction turns more than 45 degrees from the frame before.
Mean and spread over seeds.
Music mode: the validation dance's own song where the data has audio (Tang: waltz, rumba,
cha-cha), else (CMU modern, salsa: no audio) the validation dance's own melody line, a held-out
line, played back and forth where it is shorter than the take (core.melody.mirror_to); Beat Sync off (benchmarks/beats.py measures it on). Foot skating: the horizontal speed of
each foot point within 2.5 cm of the floor, weighted by 2 - 2^(h / 2.5 cm).

The table is the per-style section of benchmarks/RESULTS.md: benchmarks/quality.py writes it with
the rest, this script alone rewrites only that section (or, with --out, writes it to a new file).

    python benchmarks/quality_styles.py [--seeds 8] [--seconds 30] [--weights W --out F]
"""
import argparse
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from dance_synth_addon.core import blas, dejitter, melody, seam, skeleton, synth  # noqa: E402
from training import data as data_mod, evaluate as E  # noqa: E402
from training.evaluate import foot_points, lowest_foot, skating, stretch_travels, travel  # noqa: E402,F401 - the per-style measures

SEAM_S = seam.SEAM_S
BELOW_M = 0.01
SNAP_DEG = 45.0          # a bone turning this far between two frames (30 fps) is a snap on screen
STILL_SHARE = 0.25       # a 5 s window under this share of its style's mean horizontal kinetic energy is still
EDGE_S = 10.0            # a take's energy in its first and its last this many seconds (does it fade?)


SEEDS = 8                # 4 hid seams of 2.7-6.7x that 8 show
HELD_OUT_DRAWS = 40      # groups of held-out training dances per style
SECONDS = 30.0
BEGIN = "<!-- per-style section: benchmarks/quality_styles.py -->"
END = "<!-- end of the per-style section -->"
RESULTS = os.path.join(ROOT, "benchmarks", "RESULTS.md")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=SEEDS)
    ap.add_argument("--seconds", type=float, default=SECONDS)
    ap.add_argument("--out", default=RESULTS, help="the file whose per-style section is (re)written")
    ap.add_argument("--weights", help="a weights file to judge instead of the bundled one")
    args = ap.parse_args()
    text = section(measure(synth.load_model(args.weights), args.seeds, args.seconds), args.seeds, args.seconds)
    print(text)
    write_section(args.out, text)


def snaps(skel, pos):
    """Frames (per 1,000) in which some bone (parent joint to joint, world positions (T, J, 3))
    turns more than SNAP_DEG from the frame before, and the largest such turn (degrees). Bone
    directions, not joint rotations: a twist about the bone does not move the figure, and the
    real dances' rotations hold such twist flips (up to 180 degrees between frames)."""
    par = np.asarray(skel.parents)
    j = np.where(par >= 0)[0]
    b = pos[:, j] - pos[:, par[j]]
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-9)
    turn = np.degrees(np.arccos(np.clip(np.sum(b[1:] * b[:-1], axis=-1), -1.0, 1.0))).max(axis=1)
    return 1000.0 * float(np.mean(turn > SNAP_DEG)), float(turn.max())


def still_share(windows, ref_mean, J):
    """The share of kinetic windows (N, 3J) whose horizontal kinetic energy summed over the J joints
    is under STILL_SHARE of ref_mean (the style's training windows' mean of that sum)."""
    w = np.asarray(windows)
    return float(np.mean(w[:, :J].sum(1) < STILL_SHARE * ref_mean)) if len(w) else float("nan")


def energy_at_ends(windows, ref_mean, J, seconds=EDGE_S):
    """(first, last): the horizontal kinetic energy summed over the J joints of the kinetic windows
    (N, 3J) within a take's first and last `seconds`, over ref_mean (the style's training windows')."""
    w = np.asarray(windows)[:, :J].sum(1)
    n = max(1, int((seconds - E.KINETIC_WINDOW_S) / E.KINETIC_HOP_S + 1e-6) + 1)
    return float(w[:n].mean() / ref_mean), float(w[-n:].mean() / ref_mean)


def held_out_real(train_windows, unit, n_windows, draws=HELD_OUT_DRAWS, seed=0):
    """FID_k of real dances the reference does not hold, in the table's unit: `draws` times, training
    dances drawn at random until they hold n_windows kinetic windows (a take's), scored against the
    other training dances' windows; draws that leave fewer than n_windows behind are skipped.
    train_windows: [(n_i, D)] per dance. -> (median, 10th, 90th percentile) or None."""
    rng = np.random.default_rng(seed)
    per = [w for w in train_windows if len(w)]
    out = []
    for _ in range(draws):
        group, n = [], 0
        for i in rng.permutation(len(per)):
            group.append(i)
            n += len(per[i])
            if n >= n_windows:
                break
        rest = [per[j] for j in range(len(per)) if j not in group]
        if n < n_windows or sum(len(w) for w in rest) < n_windows:
            continue
        out.append(E.frechet(np.concatenate([per[i] for i in group]), np.concatenate(rest)) / unit)
    return tuple(float(v) for v in np.percentile(out, [50, 10, 90])) if out else None


def validation_songs(seqs, fps):
    """{song: melody line at fps} of the validation dances that have audio (Tang)."""
    return {song: melody.music_melody_line(y, 22050, fps)
            for song, name, y in data_mod.tang_songs(seqs, valid=True, sr=22050)}


def music_request(dance, songs, T):
    """(line, melody_source) of music mode for a validation dance: its song's melody line where it
    has one (held at its end), else its own line (CMU dances are 4-21 s: played back and forth)."""
    if dance.get("song") in songs:
        return melody.hold_to(songs[dance["song"]], T), "music"
    return melody.mirror_to(dance["melody"], T), "curve"


def measure(model, seeds=SEEDS, seconds=SECONDS, log=print):
    """-> [(style, results or None)]: every style's takes measured against its own real dances."""
    fps, skel = model.fps, model.skel
    dskel, seqs, _ = data_mod.load_dataset(fps, log=lambda *_: None)
    songs = validation_songs(seqs, fps)
    take_windows = int((seconds - E.KINETIC_WINDOW_S) / E.KINETIC_HOP_S + 1e-6) + 1   # a fresh take's
    rows = []
    for style in model.styles:
        val = data_mod.dances(seqs, style, valid=True)
        train = data_mod.dances(seqs, style, valid=False)
        if not val or not train:
            rows.append((style, None))
            continue
        train_pos = [E.decode_fk(dskel, d["features"])[0] for d in train]
        train_k = [np.array(E.kinetic_windows(p, fps)) for p in train_pos]
        ref = np.concatenate([k for k in train_k if len(k)])
        J = len(skel.names)
        ref_kh = float(ref[:, :J].sum(1).mean())
        val_pg = [E.decode_fk(dskel, d["features"]) for d in val]
        val_k = np.array([k for p, _ in val_pg for k in E.kinetic_windows(p, fps)])
        unit = E.frechet(val_k, ref)
        real_skate = np.mean([skating(dskel, p, g, fps) for p, g in val_pg])
        real_slide = np.mean([E.support_slide(dskel, p, g, fps) for p, g in val_pg])
        real_travel = [float(np.median(stretch_travels(p, fps))) for p, _ in val_pg]
        all_travel = [t for p in [p for p, _ in val_pg] + train_pos for t in stretch_travels(p, fps)]
        real_below = np.mean(np.concatenate([lowest_foot(dskel, p, g) < -BELOW_M for p, g in val_pg]))
        real_jitter = np.median([dejitter.jitter_share(p, fps) for p, _ in val_pg])
        real_snaps = [snaps(dskel, p) for p, _ in val_pg]
        res = {"unit": unit, "real_travel": real_travel, "held_out": held_out_real(train_k, unit, take_windows),
               "all_travel": (min(all_travel), max(all_travel)), "real_below": real_below, "n_val": len(val),
               "real_snaps": (float(np.mean([r[0] for r in real_snaps])), max(r[1] for r in real_snaps)),
               "real_still": still_share(val_k, ref_kh, J), "train_still": still_share(ref, ref_kh, J)}
        T = int(seconds * fps)
        for mode in ("random", "music"):
            per_seed = []
            for seed in range(seeds):
                line, src = music_request(val[seed % len(val)], songs, T) if mode == "music" else (None, "curve")
                m = synth.generate(style, seconds, seed=seed, model=model, melody=line, melody_source=src)[0]
                pos, grot = skeleton.fk(skel, m.local_rot, m.root_pos)
                k = np.array(E.kinetic_windows(pos[m.lead_in:], fps))
                per_seed.append({"fid_k": E.frechet(k, ref) / unit,
                                 "skate": skating(skel, pos, grot, fps) / real_skate,
                                 "slide": E.support_slide(skel, pos, grot, fps) / real_slide,
                                 "seam": seam.seam_ratio(pos, fps, SEAM_S),
                                 "below": float(np.mean(lowest_foot(skel, pos, grot) < -BELOW_M)),
                                 "travel": travel(pos, fps),
                                 "jitter": dejitter.jitter_share(pos[m.lead_in:], fps) / real_jitter,
                                 "snaps": snaps(skel, pos[m.lead_in:]),
                                 "still": still_share(k, ref_kh, J),
                                 "ends": energy_at_ends(k, ref_kh, J)})
            res[mode] = per_seed
        rows.append((style, res))
        log(f"{style} done")
    return rows


def section(rows, seeds, seconds):
    """The per-style section of RESULTS.md (between BEGIN and END)."""
    about = __doc__.split("\n\n")[0].replace("\n", " ")
    return "\n".join([BEGIN, "## Quality per style", "",
                      f"Generated by `benchmarks/quality_styles.py` ({seeds} seeds, {seconds:g} s takes, generate() "
                      f"defaults; OpenBLAS kernels {blas.core_name()}: a seed's take is the same dance only under "
                      f"the same kernels, core/blas.py). {about}", ""] + table(rows) + [END])


def write_section(path, text):
    """Put the section into `path` in place of its old one (at the end if it has none; a new file if none)."""
    old = open(path).read() if os.path.exists(path) else ""
    if BEGIN in old and END in old:
        new = old[:old.index(BEGIN)] + text + old[old.index(END) + len(END):]
    else:
        new = old.rstrip("\n") + ("\n\n" if old else "") + text + "\n"
    with open(path, "w") as f:
        f.write(new)


def ms(vals, fmt="{:.2f}"):
    v = np.asarray(vals, np.float64)
    return (fmt + " ± " + fmt).format(np.nanmean(v), np.nanstd(v))


def table(rows):
    """Two tables: how real the takes are, and their defects."""
    real = ["| style | mode | FID_k (x real) per seed | held-out real dances' FID_k (x real; median, p10-p90) "
            "| foot skating (x real) | support foot slide (x real) | 7-15 Hz jitter (x real) "
            "| travel in 30 s, m (validation; all real stretches; takes outside them) |", "|---|---|---|---|---|---|---|---|"]
    defects = ["| style | mode | seam (x p99; median / max) | foot > 1 cm below floor "
               f"| frames with a bone turning > {SNAP_DEG:g} deg, per 1,000 (largest turn; real) "
               "| still 5 s windows (%; validation, training dances) "
               f"| energy in the first / last {EDGE_S:g} s (x training dances) |", "|---|---|---|---|---|---|---|"]
    for style, res in rows:
        if res is None:
            real.append(f"| {style} | - | no validation dances | | | | | |")
            defects.append(f"| {style} | - | no validation dances | | | | |")
            continue
        for mode in ("random", "music"):
            r = res[mode]
            seams = [x["seam"] for x in r]
            fids = ", ".join(f"{x['fid_k']:.1f}" for x in r)
            h = res["held_out"]
            held = "-" if h is None else f"{h[0]:.1f} ({h[1]:.1f}-{h[2]:.1f})"
            real.append(f"| {style} | {mode} | {fids} | {held} | {ms([x['skate'] for x in r])} | {ms([x['slide'] for x in r])} | "
                        f"{ms([x['jitter'] for x in r])} | {ms([x['travel'] for x in r], '{:.1f}')} "
                        f"({', '.join(f'{t:.1f}' for t in res['real_travel'])}; "
                        f"{res['all_travel'][0]:.1f}-{res['all_travel'][1]:.1f}; "
                        f"{sum(not res['all_travel'][0] <= x['travel'] <= res['all_travel'][1] for x in r)} outside) |")
            defects.append(f"| {style} | {mode} | {np.median(seams):.2f} / {np.max(seams):.2f} | "
                           f"{ms([100 * x['below'] for x in r], '{:.1f}')} % (real {100 * res['real_below']:.1f} %) | "
                           f"{np.mean([x['snaps'][0] for x in r]):.1f} ({max(x['snaps'][1] for x in r):.0f} deg; real "
                           f"{res['real_snaps'][0]:.1f}, {res['real_snaps'][1]:.0f} deg) | "
                           f"{ms([100 * x['still'] for x in r], '{:.0f}')} ({100 * res['real_still']:.0f}, "
                           f"{100 * res['train_still']:.0f}) | "
                           f"{ms([x['ends'][0] for x in r])} / {ms([x['ends'][1] for x in r])} |")
    return real + ["", "Defects:", ""] + defects

if __name__ == "__main__":
    main()
