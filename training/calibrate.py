"""Calibrate a weights file's sampling per style from the training dances and write it into its
meta: sampling.stage_radius (core/stage.py), how far a take's slow wandering may go, the 90th
percentile over the style's training dances of how far their slow path (2 s smoothing) gets in
30 s; sampling.jitter_share (core/dejitter.py), the median over them of the share of joint-velocity
power at 7-15 Hz. Validation dances are not read: they stay the unit of the benchmarks.

    python training/calibrate.py [WEIGHTS] [--data-dir DIR] [--dry-run]
"""
import argparse
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from dance_synth_addon.core import dejitter, features, skeleton, stage, weights as wmod  # noqa: E402
from training import data as data_mod  # noqa: E402

STAGE_PERCENTILE = 90


def stage_radii(skel, seqs, styles, fps):
    """{style: m}: STAGE_PERCENTILE over the style's training dances of their slow travel."""
    out = {}
    for style in styles:
        ds = [d for d in seqs if d["style"] == style and not d["valid"] and not d["mirrored"]]
        if ds:
            out[style] = float(np.percentile([stage.slow_travel(features.decode(skel, d["features"])[1][:, [0, 2]], fps)
                                              for d in ds], STAGE_PERCENTILE))
    return out


def jitter_shares(skel, seqs, styles, fps):
    """{style: share}: the median over the style's training dances of dejitter.jitter_share."""
    out = {}
    for style in styles:
        ds = [d for d in seqs if d["style"] == style and not d["valid"] and not d["mirrored"]]
        if ds:
            out[style] = float(np.median([dejitter.jitter_share(skeleton.fk(skel, *features.decode(skel, d["features"])[:2])[0], fps)
                                          for d in ds]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("weights", nargs="?", default=wmod.DEFAULT_PATH)
    ap.add_argument("--data-dir", default=data_mod.DATA_DIR)
    ap.add_argument("--dry-run", action="store_true", help="print the radii, do not rewrite the file")
    a = ap.parse_args(argv)
    tensors, meta = wmod.load(a.weights)
    skel, seqs, _ = data_mod.load_dataset(meta["fps"], a.data_dir, log=lambda *_: None)
    radii = stage_radii(skel, seqs, meta["styles"], meta["fps"])
    print("stage radius (m): " + ", ".join(f"{k} {v:.2f}" for k, v in radii.items()))
    shares = jitter_shares(skel, seqs, meta["styles"], meta["fps"])
    print("jitter share (7-15 Hz): " + ", ".join(f"{k} {v:.4f}" for k, v in shares.items()))
    if not a.dry_run:
        meta["sampling"] = dict(meta.get("sampling", {}), stage_radius=radii, jitter_share=shares)
        wmod.save(a.weights, tensors, meta)
        print(f"wrote sampling.stage_radius and sampling.jitter_share into {a.weights}")
    return radii, shares


if __name__ == "__main__":
    main()
