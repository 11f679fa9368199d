"""Beats: the numpy tracker against librosa, and dance on the beat with Beat Sync off and on.

1. Tracker vs librosa.beat.beat_track: tempo, F-measure of the beats within 70 ms, seconds per
   song, on the example song, the validation songs that have audio, and a 4-minute song.
   Meter (3/4 or 4/4, core.beats.estimate_meter) of every Tang song that has audio, whole songs
   from where the dance starts: waltz songs are 3/4, the cha-cha, rumba and tango songs 4/4.
2. Per style, music-driven takes (the example song; the style's validation songs where the data
   has them), Beat Sync 0 vs 1: Bailando's beat-alignment score against the song's beats minus the
   same score against beats shifted by a random 0.25-0.75 beat (the off-beat control), rhythm hit
   rate (a motion beat within 100 ms of a music beat), the count Beat Sync steers the steps onto
   (core.beatsync STEP_PATTERNS, by the style's step rate) and its hit rate (a motion beat within
   100 ms of a place in that count, against the same count shifted like the control), melody r (the 0.15 s lines, and both lines
   smoothed over 1 s: the energy trend without the beat-scale pulses), foot skating and FID_k as ratios
   to the style's validation dances (benchmarks/quality_styles.py's measures); and, as the takes
   with it on and off share their seeds, the change per seed: FID_k's geometric mean ratio with
   the number of seeds it improved, melody r's mean change and its spread.
3. docs/beat_sync.png: one take's music beats, motion beats and foot contacts, off and on.
Writes benchmarks/RESULTS_beats.md.

    python benchmarks/beats.py [--seeds 3]
"""
import argparse
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
sys.path.insert(0, os.path.join(ROOT, "tests"))
import quality_styles as Q  # noqa: E402
from test_beats import f_measure  # noqa: E402
from dance_synth_addon.core import audio, beats, beatsync, blas, melody, skeleton, synth  # noqa: E402
from training import data as data_mod, evaluate as E  # noqa: E402


def tracker_rows(songs):
    import librosa
    rows = []
    for name, y, sr in songs:
        t0 = time.perf_counter()
        b = beats.beat_track(y, sr)
        ours_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        tempo, ref = librosa.beat.beat_track(y=y, sr=sr, units="time")
        ref_s = time.perf_counter() - t0
        tempo = float(np.atleast_1d(tempo)[0])
        rows.append(f"| {name} | {len(y) / sr:.0f} s | {b.tempo:.2f} | {tempo:.2f} | {100 * abs(b.tempo - tempo) / tempo:.2f} % "
                    f"| {f_measure(ref, b.times):.3f} | {'yes' if b.steady else 'no'} | {ours_s:.2f} s | {ref_s:.2f} s |")
    return ["| song | length | ours BPM | librosa BPM | tempo error | F (70 ms) | steady | ours | librosa |",
            "|---|---|---|---|---|---|---|---|---|"] + rows


def meter_rows(seqs):
    rows = []
    songs = [(folder, y) for valid in (True, False) for _, folder, y in data_mod.tang_songs(seqs, valid=valid, sr=22050)]
    right = 0
    for folder, y in sorted(songs):
        expect = 3 if "_W_" in folder else 4
        b = beats.beat_track(y, 22050)
        right += b.bar == expect
        rows.append(f"| {folder} | {len(y) / 22050:.0f} s | {b.tempo:.1f} | {expect} | {b.bar} | {b.meter_margin:.2f} | "
                    f"{b.downbeats[0] if len(b.downbeats) else float('nan'):.2f} s |")
    return ([f"{right} of {len(rows)} songs in their dance's meter; margin: the winner's score over the other meter's.", "",
             "| song | length | BPM | meter of the dance | estimated | margin | first downbeat |",
             "|---|---|---|---|---|---|---|"] + rows)


def bas(motion_b, music_b):
    return E.beat_align_score(motion_b, music_b)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--weights", help="a weights file to judge instead of the bundled one")
    ap.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "RESULTS_beats.md"))
    ap.add_argument("--plot", default=os.path.join(ROOT, "docs", "beat_sync.png"), help="'' for none")
    args = ap.parse_args()
    model = synth.load_model(args.weights)
    fps, skel = model.fps, model.skel
    dskel, seqs, _ = data_mod.load_dataset(fps, log=lambda *_: None)
    ex_y, ex_sr = audio.load(os.path.join(ROOT, "examples", "example_song.wav"))
    songs = [("example song", ex_y, ex_sr)]
    val_songs = {}
    for song, name, y in data_mod.tang_songs(seqs, valid=True, sr=22050):
        songs.append((f"validation song {song}", y, 22050))
        val_songs[song] = y
    four = np.tile(ex_y, int(np.ceil(240 * ex_sr / len(ex_y))))[:int(240 * ex_sr)]
    songs.append(("example song x6 (4 min)", four, ex_sr))
    lines = ["## Beat tracker vs librosa", ""] + tracker_rows(songs)
    lines += ["", "## Meter of the Tang songs", ""] + meter_rows(seqs)
    rng = np.random.default_rng(0)
    out = ["| style | song | beat sync | BAS | off-beat control | BAS - control | hit rate | melody r | melody r, 1 s trend "
           "| count | count hit rate (control) | foot skating (x real) | FID_k (x real) "
           "| on vs off, same seeds: FID_k ratio (geometric mean, seeds better), melody r change |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    plot_case = None
    for style in model.styles:
        val = data_mod.dances(seqs, style, valid=True)
        train = data_mod.dances(seqs, style, valid=False)
        cases = [("example", ex_y, ex_sr)] + [(d["song"], val_songs[d["song"]], 22050) for d in val
                                              if d.get("song") in val_songs][:1]
        ref = unit = real_skate = None
        if val and train:
            ref = E.dances_kinetic_windows(dskel, train, fps)
            vp = [E.decode_fk(dskel, d["features"]) for d in val]
            unit = E.frechet(np.array([k for p, _ in vp for k in E.kinetic_windows(p, fps)]), ref)
            real_skate = np.mean([Q.skating(dskel, p, g, fps) for p, g in vp])
        for song, y, sr in cases:
            y = y[: int(40 * sr)]
            b = beats.beat_track(y, sr)
            line = melody.music_melody_line(y, sr, fps)
            secs = len(line) / fps
            off_vals = None
            for sync in (0.0, 1.0):
                vals, names = [], []
                for seed in range(args.seeds):
                    m = synth.generate(style, secs, seed=seed, model=model, melody=line, melody_source="music",
                                       beats=b, beat_sync=sync)[0]
                    pos, grot = skeleton.fk(skel, m.local_rot, m.root_pos)
                    mb = beatsync.motion_beats(pos, fps)
                    music = b.times[b.times > m.lead_in / fps]
                    shift = rng.uniform(0.25, 0.75) * 60.0 / b.tempo
                    off = music + shift
                    # the steps Beat Sync steers onto (the same for the take with it off)
                    count, count_name = beatsync.target_beats(b, None, style,
                                                              step_s=model.step_interval.get(style, synth.STEP_S))
                    count = count[count > m.lead_in / fps]
                    names.append(count_name)
                    k = np.array(E.kinetic_windows(pos[m.lead_in:], fps))
                    S = m.lead_in
                    trend = np.corrcoef(melody.gaussian_smooth(m.requested[S:], fps), melody.gaussian_smooth(m.melody[S:], fps))[0, 1]
                    vals.append([bas(mb, music), bas(mb, off), E.rhythm_hit_rate(mb, music), m.info.get("melody_r", np.nan), trend,
                                 E.rhythm_hit_rate(mb, count), E.rhythm_hit_rate(mb, count + shift),
                                 Q.skating(skel, pos, grot, fps) / real_skate if real_skate else np.nan,
                                 E.frechet(k, ref) / unit if ref is not None else np.nan])
                    if plot_case is None and style == "waltz" and song == "example" and seed == 0:
                        plot_case = {}
                    if plot_case is not None and style == "waltz" and song == "example" and seed == 0:
                        plot_case[sync] = (mb, m.contacts, b.times, secs)
                v = np.array(vals)
                mean = np.nanmean(v, axis=0)
                paired = "-"
                if off_vals is None:
                    off_vals = v
                else:       # the same seeds with Beat Sync off: the spread of the change, not of the takes
                    dr = v[:, 3] - off_vals[:, 3]
                    paired = f"{np.nanmean(dr):+.3f} ± {np.nanstd(dr):.3f}"
                    if ref is not None:
                        ratio = np.exp(np.mean(np.log(v[:, 8] / off_vals[:, 8])))
                        paired = f"x{ratio:.2f} ({int(np.sum(v[:, 8] < off_vals[:, 8]))} of {len(v)}), " + paired
                out.append(f"| {style} | {song} | {'on' if sync else 'off'} | {mean[0]:.3f} | {mean[1]:.3f} | "
                           f"{mean[0] - mean[1]:+.3f} ± {np.std(v[:, 0] - v[:, 1]):.3f} | {mean[2]:.2f} | {mean[3]:.2f} | "
                           f"{mean[4]:.2f} | {max(set(names), key=names.count)} | {mean[5]:.2f} ({mean[6]:.2f}) | "
                           f"{f2(mean[7])} | {f2(mean[8], 1)} | {paired} |")
        print(style, "done", flush=True)
    lines += ["", "## Dance on the beat, Beat Sync off vs on", "",
              f"Music-driven takes of the song's first 40 s, {args.seeds} seeds (OpenBLAS kernels {blas.core_name()}: "
              "other kernels sample other dances from the same seeds); mean (± std over seeds of BAS - control).",
              ""] + out
    print("\n".join(lines))
    with open(args.out, "w") as f:
        f.write("# Beats\n\nGenerated by `benchmarks/beats.py`.\n\n" + "\n".join(lines) + "\n")
    if plot_case and args.plot:
        plot(plot_case, args.plot)


def f2(v, digits=2):
    """A table cell: '-' for a measure the style has none of (no validation dances)."""
    return "-" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def plot(case, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, 1, figsize=(11, 4.2), sharex=True)
    for ax, sync in zip(axes, (0.0, 1.0)):
        mb, contacts, music, secs = case[sync]
        t = np.arange(len(contacts)) / 30.0
        for x in music[music < 12]:
            ax.axvline(x, color="tab:blue", lw=1.2, alpha=0.7)
        ax.plot(mb[mb < 12], np.full((mb < 12).sum(), 0.5), "v", color="tab:red", ms=8, label="motion beats")
        ax.fill_between(t[t < 12], 0.0, 0.2 * contacts[t < 12, 0], color="tab:green", alpha=0.5, label="left foot contact")
        ax.fill_between(t[t < 12], 0.8, 0.8 + 0.2 * contacts[t < 12, 1], color="tab:olive", alpha=0.5, label="right foot contact")
        ax.set_ylim(0, 1)
        ax.set_yticks([])
        ax.set_title(f"waltz on the example song, Beat Sync {'on' if sync else 'off'} (blue: music beats)", fontsize=9)
    axes[0].legend(loc="upper right", fontsize=7, ncol=3)
    axes[1].set_xlabel("seconds")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
