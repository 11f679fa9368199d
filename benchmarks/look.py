"""Pictures to look at: a strip of poses, the requested vs produced melody line, foot contacts.

    python benchmarks/look.py --style waltz --out docs/look_waltz.png [--audio song.wav]
"""
import argparse
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from dance_synth_addon.core import audio, melody, synth, weights as W  # noqa: E402
from dance_synth_addon.core.skeleton import fk  # noqa: E402


def main():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default=W.DEFAULT_PATH)
    ap.add_argument("--style", default="waltz")
    ap.add_argument("--audio", default=os.path.join(ROOT, "examples", "example_song.wav"))
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    model = synth.Model(a.weights)
    y, sr = audio.load(a.audio)
    line = melody.music_melody_line(y, sr, model.fps)[: int(a.seconds * model.fps)]
    m = synth.generate(a.style, a.seconds, seed=a.seed, melody=line, model=model)[0]
    pos, _ = fk(m.skeleton, m.local_rot, m.root_pos)
    fig = plt.figure(figsize=(16, 9))
    n = 10
    frames = np.linspace(m.lead_in, m.frames - 1, n).astype(int)
    for k, f in enumerate(frames):
        ax = fig.add_subplot(3, n, k + 1)
        p = pos[f] - pos[f, 0] * np.array([1, 0, 1])
        for j, pj in enumerate(m.skeleton.parents):
            if pj >= 0:
                nm = m.skeleton.names[j]
                ax.plot([p[j, 0], p[pj, 0]], [p[j, 1], p[pj, 1]],
                        "b-" if "Left" in nm else ("r-" if "Right" in nm else "k-"), lw=2)
        ax.axhline(0, color="0.6")
        ax.set_xlim(-0.9, 0.9)
        ax.set_ylim(-0.05, 1.9)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(f"{f / model.fps:.1f} s", fontsize=8)
    t = np.arange(m.frames) / model.fps
    ax = fig.add_subplot(3, 1, 2)
    ax.plot(t, m.requested, label="requested (music melody line, scaled to the style)")
    ax.plot(t, m.melody, label="generated dance's melody line")
    S = m.lead_in
    r = np.corrcoef(m.requested[S:], m.melody[S:])[0, 1]
    ax.set_title(f"{a.style}, seed {a.seed}: melody consistency r = {r:.2f}")
    ax.set_ylabel("sum of key-joint speeds (m/s)")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(3, 1, 3)
    ax.step(t, m.contacts[:, 0] + 1.1, label="left foot contact")
    ax.step(t, m.contacts[:, 1], label="right foot contact")
    ax.plot(t, pos[:, m.skeleton.index["LeftFoot"], 1] * 5 + 1.1, lw=0.8, label="left ankle height x5")
    ax.plot(t, pos[:, m.skeleton.index["RightFoot"], 1] * 5, lw=0.8, label="right ankle height x5")
    ax.set_xlabel("seconds")
    ax.legend(fontsize=7, ncol=4)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    fig.savefig(a.out, dpi=70)
    print(f"wrote {a.out}: r = {r:.2f}")


if __name__ == "__main__":
    main()
