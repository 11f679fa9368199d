"""Checkpoint -> the add-on's weights file (dance_synth_addon/weights/tclstm.npz), DESIGN.md format.

    python training/export.py runs/cpu/last.pt [--out dance_synth_addon/weights/tclstm.npz]
    python training/export.py --refresh-melody-stats dance_synth_addon/weights/tclstm.npz

Besides the tensors it stores seed clips: 30-frame snippets of training dances per style (the
model needs real past frames to start from), and the melody statistics per style (computed from
the data here, data.melody_stats). --refresh-melody-stats rewrites only those statistics of an
existing weights file (same tensors), e.g. after data.melody_stats gained a field.
"""
import argparse
import os
import sys

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from training import data as data_mod  # noqa: E402
from dance_synth_addon.core import weights as wmod  # noqa: E402
from dance_synth_addon.core.features import layout  # noqa: E402

SEEDS_PER_STYLE = 8


def seed_clips(seqs, styles, frames, rng):
    clips, ids = [], []
    for si, st in enumerate(styles):
        cand = [d for d in seqs if d["style"] == st and not d["valid"] and len(d["features"]) > frames + 1]
        for k in range(SEEDS_PER_STYLE if cand else 0):
            d = cand[int(rng.integers(len(cand)))]
            s = int(rng.integers(0, len(d["features"]) - frames))
            clips.append(d["features"][s:s + frames])
            ids.append(si)
    return np.stack(clips).astype(np.float32), np.asarray(ids, dtype=np.int64)


def build_meta(ck):
    cfg = ck["config"]
    st = ck["stats"]
    J = len(ck["skeleton"]["names"])
    hist = ck["history"]
    summary = dict(ck["data_summary"])
    summary["skipped"] = [list(x) for x in summary.get("skipped", [])]
    return {
        "format_version": wmod.FORMAT_VERSION, "config": cfg, "fps": cfg["fps"], "skeleton": ck["skeleton"],
        "feature_layout": layout(J), "norm_mean": list(map(float, st["mean"])), "norm_std": list(map(float, st["std"])),
        "control_scale": st["control_scale"], "styles": list(cfg["styles"]), "melody_stats": st["melody"],
        "control_channels": wmod.control_channels(cfg, cfg["styles"]),
        "data_summary": summary,
        "training": {"epochs": ck["epoch"], "wall_minutes": ck.get("wall_seconds", 0) / 60.0,
                     "final_train_nll": hist[-1]["train_nll"] if hist else None,
                     "final_val_nll": hist[-1]["val_nll"] if hist else None},
    }


def export(ckpt_path, out_path, data_dir=data_mod.DATA_DIR, log=print):
    ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
    tensors = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in ck["model"].items()}
    cfg = ck["config"]
    _, seqs, _ = data_mod.load_dataset(cfg["fps"], data_dir, log=lambda *_: None)
    seqs = [d for d in seqs if d["style"] in cfg["styles"]]
    clips, ids = seed_clips(seqs, cfg["styles"], cfg["seed_frames"], np.random.default_rng(0))
    tensors["seeds"] = clips
    tensors["seed_styles"] = ids
    meta = build_meta(ck)
    meta["melody_stats"] = data_mod.melody_stats(seqs, cfg["styles"])
    wmod.save(out_path, tensors, meta)
    size = os.path.getsize(out_path)
    log(f"wrote {out_path}: {size / 2**20:.1f} MB, {sum(v.size for v in tensors.values()) / 1e6:.2f} M values, "
        f"epoch {ck['epoch']}")
    if size > 40 * 2**20:
        raise SystemExit(f"{out_path} is over 40 MB")
    return out_path


def refresh_melody_stats(path, data_dir=data_mod.DATA_DIR, log=print):
    """Recompute the melody statistics of weights file `path` from the data and rewrite it. The
    fields it already had must come out the same (same data, same split), or this refuses."""
    tensors, meta = wmod.load(path)
    _, seqs, _ = data_mod.load_dataset(meta["fps"], data_dir, log=lambda *_: None)
    new = data_mod.melody_stats(seqs, meta["styles"])
    for st, old in meta["melody_stats"].items():
        for k, v in old.items():
            if not np.allclose(v, new[st][k], rtol=1e-5, atol=1e-6):
                raise SystemExit(f"{path}: melody {k} of {st} is {v} in the file but {new[st][k]} from the data "
                                 "here: not the data it was trained on")
    meta["melody_stats"] = new
    wmod.save(path, tensors, meta)
    log(f"rewrote the melody statistics of {path} ({', '.join(sorted(new[meta['styles'][0]]))})")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint", nargs="?")
    ap.add_argument("--out", default=wmod.DEFAULT_PATH)
    ap.add_argument("--data-dir", default=data_mod.DATA_DIR)
    ap.add_argument("--refresh-melody-stats", metavar="WEIGHTS", help="rewrite this file's melody statistics only")
    a = ap.parse_args()
    if a.refresh_melody_stats:
        refresh_melody_stats(a.refresh_melody_stats, a.data_dir)
    elif a.checkpoint:
        export(a.checkpoint, a.out, a.data_dir)
    else:
        ap.error("give a checkpoint to export, or --refresh-melody-stats WEIGHTS")
