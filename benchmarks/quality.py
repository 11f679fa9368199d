"""How good are the dances? Runs training/evaluate.py and writes benchmarks/RESULTS.md: the paper's
tables (random synthesis; music-to-dance) for Real / ours / ours with the control off / acLSTM, the
paper's own numbers beside them, the field's current metrics, melody consistency, plots, and
(full mode) the quality per style against each style's own validation dances
(benchmarks/quality_styles.py).

    python benchmarks/quality.py            # full mode (about 10 minutes on 2 cores)
    python benchmarks/quality.py --small    # the CI mode: 2 styles, few clips; writes to runs/eval/

acLSTM: training/baselines/aclstm.pt (from python training/aclstm.py, model only); without it that row is absent.
"""
import argparse
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from training import evaluate as E  # noqa: E402
import quality_styles  # noqa: E402  (benchmarks/, beside this file)

# The paper's tables (Zhuang et al.), their datasets (modern / Korean dance), for reference only:
# different data, skeleton and classifier, so the values do not compare with ours directly.
PAPER_RANDOM = [("Real Dances", "6.5 / 5.6", "55.4 / 42.5", "-"), ("acLSTM", "23.4 / 22.5", "41.1 / 28.9", "7.8 / 7.5"),
                ("Ours (w/o LSTM decoder)", "15.6 / 11.7", "48.1 / 36.2", "37.9 / 24.8"),
                ("Ours", "10.6 / 7.4", "50.9 / 38.5", "40.1 / 26.3")]
PAPER_MUSIC = [("Real Dances", "6.5 / 5.6", "55.4 / 42.5", "-", "-", "57.9 % / 68.3 %"),
               ("LSTM-AE", "81.3 / 75.6", "12.4 / 10.2", "9.4 / 7.9", "8.9 / 7.6", "13.6 % / 15.1 %"),
               ("DanceNet", "15.2 / 10.4", "49.3 / 36.3", "40.1 / 30.2", "7.6 / 6.5", "56.7 % / 64.3 %"),
               ("Ours (w/o LSTM decoder)", "13.8 / 10.1", "50.3 / 35.3", "50.1 / 32.7", "42.5 / 24.9", "55.4 % / 67.3 %"),
               ("Ours", "11.2 / 7.8", "50.8 / 36.5", "48.9 / 31.9", "43.4 / 26.4", "56.2 % / 66.8 %")]

NAMES = {"real": "Real (validation dances)", "ours": "Ours (TC-LSTM, melody control)",
         "ours, control off": "Ours, control off", "ours, open loop": "Ours, open-loop control (paper's signal)", "aclstm": "acLSTM", "noise": "Noise (sanity floor)"}


def f(v, pct=False):
    if v is None or not np.isfinite(v):
        return "-"
    return f"{100 * v:.1f} %" if pct else (f"{v:.2f}" if abs(v) < 100 else f"{v:.0f}")


def table(rows, cols, head):
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        out.append("| " + " | ".join(c(r) for c in cols) + " |")
    return out


def pick(res, mode, methods, style=None):
    src = res["overall"] if style is None else [r for r in res["rows"] if r["style"] == style]
    by = {(r["method"], r["mode"]): r for r in src if "fid" in r or r["method"] == "real"}
    out = []
    for m in methods:
        # real and noise have one set of windows: their FID/Div rows are the random-mode ones
        r = by.get((m, "random")) if m in ("real", "noise") else by.get((m, mode))
        if r is not None:
            out.append(r)
    return out


def real_rhythm(res):
    rr = [r for r in res["rows"] if r["method"] == "real" and r["mode"] == "music"]
    return (float(np.mean([r["hit_rate"] for r in rr])) if rr else None,
            float(np.mean([r["bas"] for r in rr])) if rr else None, len(rr))


def _save(plt, fig, axes, xlabel, out_dir, name):
    """Legend on the first row, x label on the last, write the PNG -> its path."""
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel(xlabel)
    fig.tight_layout()
    path = os.path.join(out_dir, name)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plots(res, clips, out_dir, skel, fps, S):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    paths = {}
    music = [c for c in clips if c.method == "ours" and c.mode == "music"][:3]
    if music:
        fig, axes = plt.subplots(len(music), 1, figsize=(9, 2.2 * len(music)), squeeze=False)
        for ax, c in zip(axes[:, 0], music):
            t = np.arange(len(c.requested)) / fps
            line = E.melody_line(skel, c.pos, fps)
            r = np.corrcoef(c.requested[S:], line[S:])[0, 1]
            ax.plot(t, c.requested, label="requested (music melody line)")
            ax.plot(t, line, label="produced (dance melody line)")
            ax.axvspan(0, S / fps, color="0.9", label="seed frames")
            for b in c.music_beats:
                ax.axvline(b, color="0.7", lw=0.5)
            ax.set_title(f"{c.style}, seed group {c.seed_group}: r = {r:.2f}", fontsize=9)
            ax.set_ylabel("m/s")
        paths["melody"] = _save(plt, fig, axes, "seconds (grey lines: music beats)", out_dir, "quality_melody.png")
    from dance_synth_addon.core import features
    sel = [next((c for c in clips if c.method == m and c.mode == "random" and c.style == clips[0].style), None)
           for m in ("real", "ours, control off", "aclstm")]
    sel = [c for c in sel if c is not None]
    if sel:
        fig, axes = plt.subplots(len(sel), 1, figsize=(9, 1.9 * len(sel)), squeeze=False)
        for ax, c in zip(axes[:, 0], sel):
            p = c.pos
            con = features.foot_contacts(skel, p, fps)
            t = np.arange(len(p)) / fps
            for k, name in enumerate(("LeftFoot", "RightFoot")):
                ax.plot(t, p[:, skel.index[name], 1], label=f"{name} height")
                ax.fill_between(t, 0, con[:, k] * 0.05, alpha=0.3, step="mid")
            ax.set_title(f"{NAMES[c.method]} ({c.style}): foot height and contacts (shaded)", fontsize=9)
            ax.set_ylabel("m")
        paths["contacts"] = _save(plt, fig, axes, "seconds", out_dir, "quality_contacts.png")
    style0 = next((c.style for c in clips if c.method == "ours"), None)   # one style down the strip
    strip = [next((c for c in clips if c.method == m and c.mode == md and c.style == style0), None)
             for m, md in (("real", "random"), ("ours", "music"), ("ours, control off", "random"), ("aclstm", "random"))]
    strip = [c for c in strip if c is not None]
    if strip:
        n = 8
        fig, axes = plt.subplots(len(strip), n, figsize=(1.2 * n, 2.4 * len(strip)), squeeze=False,
                                 gridspec_kw=dict(wspace=0.0, hspace=0.35, left=0.01, right=0.99, top=0.93, bottom=0.01))
        for row, c in zip(axes, strip):
            frames = np.linspace(S if c.method != "real" else 0, len(c.pos) - 1, n).astype(int)
            for ax, fr in zip(row, frames):
                p = c.pos[fr] - c.pos[fr, 0] * np.array([1, 0, 1])
                for j, par in enumerate(skel.parents):
                    if par >= 0:
                        ax.plot([p[par, 0], p[j, 0]], [p[par, 1], p[j, 1]], "k-", lw=1.2)
                ax.set_xlim(-0.8, 0.8)
                ax.set_ylim(-0.05, 1.8)
                ax.set_aspect("equal")
                ax.axis("off")
                ax.set_title(f"{fr / fps:.1f} s", fontsize=7)
            row[0].text(-0.8, 2.0, f"{NAMES[c.method]} ({c.style})", fontsize=8)
        paths["poses"] = os.path.join(out_dir, "quality_poses.png")
        fig.savefig(paths["poses"], dpi=90)
        plt.close(fig)
    return paths


def report(res, paths, wall):
    cfg = res["config"]
    L = [f"# Quality: measured by `python benchmarks/quality.py{' --small' if cfg['seeds'] < 5 else ''}`", "",
         f"Wall time {wall / 60:.1f} min on this machine (2 cores). Styles: {', '.join(cfg['styles'])}; per style "
         f"{cfg['seeds']} seed-frame groups (30 frames from held-out dances) x {cfg['takes']} takes, "
         f"{cfg['seconds']:g} s clips (scored after the seed frames); music-to-dance: {cfg['melodies']} melody lines per seed "
         f"from {', '.join(res['songs'])}.",
         f"FID/Diversity features: our style classifier (3 temporal convs + BiLSTM), validation accuracy "
         f"**{100 * res['classifier_accuracy']:.1f} %** on {res['val_windows']} held-out windows "
         f"(chance {100 / len(cfg['styles']):.0f} %); embeddings standardised by the real training windows, "
         "so FID is in units of the real data's spread. FID compares with the real training windows of the same style.",
         ""]
    if not res["has_aclstm"]:
        L += ["acLSTM: no checkpoint found (training/baselines/aclstm.pt), so its rows are absent.", ""]
    rand_methods = ["real", "ours, control off", "aclstm", "noise"]
    L += ["## Random synthesis (paper, Table 2)", "", "All styles pooled (generated clips of every style vs the real windows of every style):", ""]
    cols = [lambda r: NAMES[r["method"]], lambda r: f(r.get("fid")), lambda r: f(r.get("div1")), lambda r: f(r.get("div2"))]
    L += table(pick(res, "random", rand_methods), cols, ["method", "FID (lower better)", "Div-I", "Div-II"])
    L += ["", "Per style (FID / Div-I / Div-II):", ""]
    head = ["style"] + [NAMES[m] for m in rand_methods]
    rows = []
    for st in cfg["styles"]:
        cells = [st]
        for m in rand_methods:
            r = next((x for x in res["rows"] if x["method"] == m and x["mode"] == "random" and x["style"] == st), None)
            cells.append("-" if r is None else f"{f(r.get('fid'))} / {f(r.get('div1'))} / {f(r.get('div2'))}")
        rows.append(cells)
    L += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(c) + " |" for c in rows]
    L += ["", "The paper's numbers (modern / Korean dance; their data, skeleton and classifier):", ""]
    L += ["| method | FID | Div-I | Div-II |", "|---|---|---|---|"] + [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in PAPER_RANDOM]
    hr, bas, n_real = real_rhythm(res)
    mus_methods = ["real", "ours", "ours, open loop", "ours, control off", "aclstm"]
    L += ["", "## Music-to-dance (paper, Table 3)", "",
          f"Rhythm hit rate: share of motion beats within {E.HIT_TOLERANCE_S:g} s of a music beat. The real row's "
          f"rhythm numbers come from the {n_real} held-out dances that have their own music; its FID/Div from all held-out windows.", ""]
    cols = [lambda r: NAMES[r["method"]], lambda r: f(r.get("fid")), lambda r: f(r.get("div1")), lambda r: f(r.get("div2")),
            lambda r: f(r.get("div3")), lambda r: f(hr if r["method"] == "real" else r.get("hit_rate"), pct=True),
            lambda r: f(bas if r["method"] == "real" else r.get("bas")), lambda r: f(r.get("melody_r"))]
    L += table(pick(res, "music", mus_methods), cols,
               ["method", "FID", "Div-I", "Div-II", "Div-III", "rhythm hit rate", "BAS", "melody r"])
    L += ["", "Per style (FID / rhythm hit rate / melody r):", ""]
    head = ["style"] + [NAMES[m] for m in mus_methods[1:]]
    rows = []
    for st in cfg["styles"]:
        cells = [st]
        for m in mus_methods[1:]:
            r = next((x for x in res["rows"] if x["method"] == m and x["mode"] == "music" and x["style"] == st), None)
            cells.append("-" if r is None else f"{f(r.get('fid'))} / {f(r.get('hit_rate'), True)} / {f(r.get('melody_r'))}")
        rows.append(cells)
    L += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(c) + " |" for c in rows]
    L += ["", "The paper's numbers (modern / Korean dance):", "",
          "| method | FID | Div-I | Div-II | Div-III | rhythm hit rate |", "|---|---|---|---|---|---|"]
    L += [f"| {' | '.join(p)} |" for p in PAPER_MUSIC]
    L += ["", "## Current metrics (AIST++-style; our feature implementations, see training/evaluate.py)", "",
          "Kinetic/geometric features standardised by the real training windows; PFC as EDGE reports it (x 10^4); "
          "foot skating = mean ankle speed while in contact (m/s). Ours in music mode; the others in random mode.", ""]
    modern = pick(res, "random", ["real"]) + pick(res, "music", ["ours", "ours, open loop"]) + pick(res, "random", ["ours, control off", "aclstm", "noise"])
    cols = [lambda r: NAMES[r["method"]], lambda r: f(r.get("fid_k")), lambda r: f(r.get("fid_g")), lambda r: f(r.get("div_k")),
            lambda r: f(r.get("div_g")), lambda r: f(bas if r["method"] == "real" else r.get("bas")),
            lambda r: f(r.get("pfc")), lambda r: f(r.get("skate"))]
    L += table(modern, cols, ["method", "FID_k", "FID_g", "Div_k", "Div_g", "BAS", "PFC", "foot skating (m/s)"])
    mc = res.get("melody_consistency") or []
    if mc:
        from dance_synth_addon.core import synth
        L += ["", "## Melody consistency (beyond the paper)", "",
              f"Pearson r between the requested and the produced dance melody line, {cfg['seconds']:g} s, {cfg['takes']} takes, "
              f"after the seed frames; 'default' is the shipped closed loop (gain {synth.CONTROL_GAIN:g}), "
              "gain 0 the paper's open-loop trend signal. Mean over styles (and curves of the kind):", "",
              "| curve kind | curves x styles | r, default | r, gain 0 |", "|---|---|---|---|"]
        for kind in ("drawn", "music", "data"):
            sel = [x["r"] for x in mc if x["kind"] == kind]
            if sel:
                L.append(f"| {kind} | {len(sel)} | {np.nanmean([x['default'] for x in sel]):.2f} | "
                         f"{np.nanmean([x['gain 0'] for x in sel]):.2f} |")
        L += ["", "Per style, default gain (drawn / music / data):", "", "| style | drawn | music | data |", "|---|---|---|---|"]
        for st in cfg["styles"]:
            cells = []
            for kind in ("drawn", "music", "data"):
                v = [x["r"]["default"] for x in mc if x["kind"] == kind and x["style"] == st]
                cells.append(f"{np.nanmean(v):.2f}" if v else "-")
            L.append(f"| {st} | " + " | ".join(cells) + " |")
    L += ["", "## Plots", ""]
    for k, p in paths.items():
        L.append(f"![{k}]({os.path.basename(p)})")
    return "\n".join(L) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--small", action="store_true")
    ap.add_argument("--out-dir", help="where RESULTS.md and the PNGs go (default: benchmarks/, or runs/eval/ with --small)")
    ap.add_argument("--aclstm", default=os.path.join(ROOT, "training", "baselines", "aclstm.pt"))
    a = ap.parse_args(argv)
    out_dir = a.out_dir or (os.path.join(ROOT, "runs", "eval") if a.small else os.path.join(ROOT, "benchmarks"))
    os.makedirs(out_dir, exist_ok=True)
    t0 = time.time()
    res = E.evaluate(E.SMALL if a.small else E.EvalConfig(), aclstm_ckpt=a.aclstm)
    from dance_synth_addon.core import synth
    m = synth.load_model()
    paths = plots(res, res["clips"], out_dir, m.skel, m.fps, m.seed_frames)
    per_style = None
    if not a.small:
        per_style = quality_styles.section(quality_styles.measure(m), quality_styles.SEEDS, quality_styles.SECONDS)
    wall = time.time() - t0
    text = report(res, paths, wall)
    if per_style is not None:     # the per-style section last, where quality_styles.py alone rewrites it
        text = text.rstrip("\n") + "\n\n" + per_style + "\n"
    with open(os.path.join(out_dir, "RESULTS.md"), "w") as fh:
        fh.write(text)
    print(text)
    print(f"wrote {os.path.join(out_dir, 'RESULTS.md')}; wall time {wall:.0f} s")
    return res


if __name__ == "__main__":
    main()
