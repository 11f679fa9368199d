"""Load and save the weights file: an .npz of float32 tensors (torch state_dict names) plus one
JSON string `meta`, read with allow_pickle=False because a weights file is untrusted input.
Any wrong version, missing key, bad shape or non-finite value raises WeightsError.
"""
import json
import os
import zipfile

import numpy as np

from .errors import WeightsError
from .features import layout
from .melody import QUANTILE_LEVELS

FORMAT_VERSION = 1
DEFAULT_PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "weights", "tclstm.npz")
_META_KEYS = ("format_version", "config", "fps", "skeleton", "feature_layout", "norm_mean", "norm_std",
              "control_scale", "styles", "melody_stats", "data_summary")
_MAX_BYTES = 200 * 1024 * 1024


def expected_shapes(cfg, D, n_styles):
    """Every tensor the model needs, by torch state_dict name -> shape."""
    ch, code, H = cfg["channels"], cfg["code"], cfg["lstm_hidden"]
    K = cfg["control_points"] + 1 + n_styles
    ki, kr = cfg["input_kernel"], cfg["res_kernel"]
    s = {"in1.weight": (ch, D, ki), "in1.bias": (ch,), "in2.weight": (ch, ch, ki), "in2.bias": (ch,)}
    for b in range(len(cfg["dilations"])):
        p = f"blocks.{b}."
        s.update({p + "dil.weight": (2 * ch, ch, kr), p + "dil.bias": (2 * ch,),
                  p + "cond.weight": (2 * ch, K, 1), p + "cond.bias": (2 * ch,),
                  p + "res.weight": (ch, ch, 1), p + "res.bias": (ch,),
                  p + "skip.weight": (code, ch, 1), p + "skip.bias": (code,)})
    for layer in range(cfg["lstm_layers"]):
        cin = code if layer == 0 else H
        s.update({f"lstm.weight_ih_l{layer}": (4 * H, cin), f"lstm.weight_hh_l{layer}": (4 * H, H),
                  f"lstm.bias_ih_l{layer}": (4 * H,), f"lstm.bias_hh_l{layer}": (4 * H,)})
    s["head.weight"] = (2 * (D - 2) + 2, H)
    s["head.bias"] = (2 * (D - 2) + 2,)
    return s


def validate(tensors, meta, name="weights"):
    for k in _META_KEYS:
        if k not in meta:
            raise WeightsError(f"{name}: meta lacks {k!r}")
    if meta["format_version"] != FORMAT_VERSION:
        raise WeightsError(f"{name}: format version {meta['format_version']!r}, this add-on reads {FORMAT_VERSION}")
    cfg = meta["config"]
    try:
        J = len(meta["skeleton"]["names"])
        D = layout(J)["size"]
        shapes = expected_shapes(cfg, D, len(meta["styles"]))
    except (KeyError, TypeError, ValueError) as e:
        raise WeightsError(f"{name}: meta is incomplete ({e!r})") from None
    if cfg["res_kernel"] != 2:     # the streaming step keeps one past tap per dilated conv
        raise WeightsError(f"{name}: res_kernel {cfg['res_kernel']!r}; this add-on's runtime supports 2")
    if meta["feature_layout"] != layout(J):
        raise WeightsError(f"{name}: feature layout differs from this add-on's")
    for key, shape in shapes.items():
        if key not in tensors:
            raise WeightsError(f"{name}: missing tensor {key!r}")
        if tuple(tensors[key].shape) != tuple(shape):
            raise WeightsError(f"{name}: tensor {key!r} has shape {tuple(tensors[key].shape)}, expected {tuple(shape)}")
        if not np.all(np.isfinite(tensors[key])):
            raise WeightsError(f"{name}: tensor {key!r} has non-finite values")
    for key in ("norm_mean", "norm_std"):
        if len(meta[key]) != D or not np.all(np.isfinite(meta[key])):
            raise WeightsError(f"{name}: {key} must be {D} finite numbers")
    if min(meta["norm_std"]) <= 0:
        raise WeightsError(f"{name}: norm_std must be positive")
    for st in meta["styles"]:
        if st not in meta["melody_stats"]:
            raise WeightsError(f"{name}: no melody statistics for style {st!r}")
        q = meta["melody_stats"][st].get("quantiles")      # optional: older files map music linearly
        if q is not None:
            q = np.asarray(q, dtype=np.float64)
            if q.shape != (len(QUANTILE_LEVELS),) or not np.all(np.isfinite(q)) or np.any(np.diff(q) < 0):
                raise WeightsError(f"{name}: melody quantiles of {st!r} must be {len(QUANTILE_LEVELS)} finite, "
                                   "non-decreasing numbers")
    if "seeds" in tensors:
        seeds = tensors["seeds"]
        if seeds.ndim != 3 or seeds.shape[2] != D or "seed_styles" not in tensors \
                or tensors["seed_styles"].shape != (seeds.shape[0],):
            raise WeightsError(f"{name}: seeds must be (n, frames, {D}) with matching seed_styles")
        if np.any(tensors["seed_styles"] < 0) or np.any(tensors["seed_styles"] >= len(meta["styles"])):
            raise WeightsError(f"{name}: seed_styles out of range")
    return shapes


def load(path=DEFAULT_PATH):
    """path -> (tensors dict name -> float32 array, meta dict)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise WeightsError(f"{path}: no weights file here")
    if os.path.getsize(path) > _MAX_BYTES:
        raise WeightsError(f"{path}: larger than {_MAX_BYTES // 2**20} MB, not a dance_synth weights file")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "meta" not in z.files:
                raise WeightsError(f"{path}: not a dance_synth weights file (no 'meta')")
            meta = json.loads(str(z["meta"]))
            tensors = {k: np.asarray(z[k]) for k in z.files if k != "meta"}
    except WeightsError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError, UnicodeDecodeError, TypeError,
            RuntimeError, NotImplementedError) as e:
        raise WeightsError(f"{path}: unreadable weights file ({type(e).__name__}: {e})") from None
    if not isinstance(meta, dict):
        raise WeightsError(f"{path}: meta is not a JSON object")
    for k, v in tensors.items():
        if v.dtype.kind not in "fi":
            raise WeightsError(f"{path}: tensor {k!r} has dtype {v.dtype}")
    try:
        validate(tensors, meta, path)
    except (TypeError, KeyError, ValueError, AttributeError, IndexError) as e:
        raise WeightsError(f"{path}: malformed meta ({type(e).__name__}: {e})") from None
    tensors = {k: (v.astype(np.float32) if v.dtype.kind == "f" else v) for k, v in tensors.items()}
    return tensors, meta


def save(path, tensors, meta):
    validate(tensors, meta, path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    arrays = {k: np.asarray(v) for k, v in tensors.items()}
    np.savez_compressed(path, meta=np.array(json.dumps(meta)), **arrays)
