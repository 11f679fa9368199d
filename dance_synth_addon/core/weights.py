"""Load and save the weights file: an .npz of float32 tensors (torch state_dict names) plus one
JSON string `meta`, read with allow_pickle=False because a weights file is untrusted input.
Any wrong version, missing key, bad shape or non-finite value raises WeightsError.
"""
import json
import os
import tokenize
import zipfile

import numpy as np

from .errors import WeightsError
from .features import layout
from .melody import QUANTILE_LEVELS
from .outputs import atomic_write

FORMAT_VERSION = 1
DEFAULT_PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "weights", "tclstm.npz")
_META_KEYS = ("format_version", "config", "fps", "skeleton", "feature_layout", "norm_mean", "norm_std",
              "control_scale", "styles", "melody_stats", "data_summary")
_MAX_BYTES = 200 * 1024 * 1024      # the file on disk (the bundled one: 12.4 MB)
_MAX_UNPACKED = 512 * 1024 * 1024   # its members unpacked (bundled: 14.1 MB), checked before unpacking
_MAX_MEMBERS = 4096
# what a real weights file can hold: the runtime allocates by these (rings, buffers, frames), so a
# file's claims are checked against them before any network is built
_INT_LIMITS = {"channels": (1, 4096), "code": (1, 8192), "lstm_hidden": (1, 8192), "lstm_layers": (1, 8),
               "control_points": (1, 64), "input_kernel": (1, 16), "res_kernel": (2, 2), "seed_frames": (1, 600)}
_MAX_BLOCKS, _MAX_DILATION = 64, 4096
_FPS_RANGE = (1.0, 240.0)
_MAX_STYLES, _MAX_JOINTS = 64, 256


PHASE_CHANNELS = ("beat_sin", "beat_cos")


def control_size(control_points, n_styles, beat_phase):
    """How many control inputs the model takes (control_channels lists them)."""
    return control_points + 1 + n_styles + (len(PHASE_CHANNELS) if beat_phase else 0)


def control_channels(cfg, styles):
    """The model's control inputs in order: the melody trend's points, the control flag, the
    style one-hot, and (config beat_phase) the beat phase's sin and cos."""
    out = [f"trend_{k + 1}" for k in range(cfg["control_points"])] + ["control_on"]
    out += [f"style_{st}" for st in styles]
    return out + (list(PHASE_CHANNELS) if cfg.get("beat_phase", False) else [])


def expected_shapes(cfg, D, n_styles):
    """Every tensor the model needs, by torch state_dict name -> shape."""
    ch, code, H = cfg["channels"], cfg["code"], cfg["lstm_hidden"]
    K = control_size(cfg["control_points"], n_styles, cfg.get("beat_phase", False))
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


# optional meta "sampling": {"stage_radius": {style: m}}, how far a take's hips may go from its start
# (core/stage.py), and {"jitter_share": {style: share}}, the share of joint-velocity power at
# 7-15 Hz a take is smoothed down to (core/dejitter.py); both from the style's training dances
# (training/calibrate.py); absent = no bound, no filter. {"step_interval": {style: s}}, the style's
# median motion-beat interval, which picks the music's count for the beat-phase input;
# {"pin_strength": {style: 0..1}}, how much of a contact foot's own glide the foot lock takes out
# (core/footlock.py; absent = 1, fully pinned); {"still_z": {style: z}}, the 5 s melody level, in
# style stds from its mean, under which a random take counts as standing still and goes on afresh
# (core/synth.py keep_moving; absent = never); {"reread_temperature": {style: t}}, the styles whose
# takes hand the network each sampled frame's features re-derived from its own rotations
# (core/features.py rederive, Settings.reread), sampled at t times the temperature (absent = as drawn)
STAGE_RADIUS_RANGE = (0.1, 100.0)
JITTER_SHARE_RANGE = (0.0, 1.0)         # a share of the power
STEP_INTERVAL_RANGE = (0.1, 5.0)        # s between a style's motion beats (the beat-phase input's count)
PIN_STRENGTH_RANGE = (0.0, 1.0)
STILL_Z_RANGE = (-10.0, 0.0)
REREAD_TEMPERATURE_RANGE = (0.05, 3.0)
SAMPLING_MAPS = (("stage_radius", STAGE_RADIUS_RANGE, "metres"), ("jitter_share", JITTER_SHARE_RANGE, "shares"),
                 ("step_interval", STEP_INTERVAL_RANGE, "seconds"), ("pin_strength", PIN_STRENGTH_RANGE, "strengths"),
                 ("still_z", STILL_Z_RANGE, "levels"), ("reread_temperature", REREAD_TEMPERATURE_RANGE, "temperatures"))


def _int_in(v, lo, hi):
    return isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi


def _number_in(v, lo, hi):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) and lo <= v <= hi


def check_limits(meta, name="weights"):
    """The meta fields the runtime sizes its buffers by, against what a real file can hold."""
    cfg = meta["config"]
    if not isinstance(cfg, dict):
        raise WeightsError(f"{name}: config is not an object")
    for key, (lo, hi) in _INT_LIMITS.items():
        if not _int_in(cfg.get(key), lo, hi):
            hint = "; this add-on's runtime supports 2" if key == "res_kernel" else ""
            raise WeightsError(f"{name}: config {key} must be an integer from {lo} to {hi}, got {cfg.get(key)!r}{hint}")
    dil = cfg.get("dilations")
    if not isinstance(dil, (list, tuple)) or not 1 <= len(dil) <= _MAX_BLOCKS \
            or not all(_int_in(d, 1, _MAX_DILATION) for d in dil):
        raise WeightsError(f"{name}: config dilations must be 1 to {_MAX_BLOCKS} integers from 1 to "
                           f"{_MAX_DILATION}, got {str(dil)[:80]}")
    if not isinstance(cfg.get("beat_phase", False), bool):
        raise WeightsError(f"{name}: config beat_phase must be true or false, got {cfg.get('beat_phase')!r}")
    lo_s, hi_s = cfg.get("log_sigma_min"), cfg.get("log_sigma_max")
    if not (_number_in(lo_s, -50, 50) and _number_in(hi_s, -50, 50) and lo_s < hi_s):
        raise WeightsError(f"{name}: config log_sigma_min < log_sigma_max must be numbers in -50..50")
    if not _number_in(meta["fps"], *_FPS_RANGE):
        raise WeightsError(f"{name}: fps must be a number from {_FPS_RANGE[0]:g} to {_FPS_RANGE[1]:g}, "
                           f"got {meta['fps']!r}")
    if not _number_in(meta["control_scale"], 1e-9, 1e9):
        raise WeightsError(f"{name}: control_scale must be a positive number, got {meta['control_scale']!r}")
    styles = meta["styles"]
    if not isinstance(styles, (list, tuple)) or not 1 <= len(styles) <= _MAX_STYLES \
            or not all(isinstance(x, str) and 0 < len(x) <= 64 for x in styles) or len(set(styles)) != len(styles):
        raise WeightsError(f"{name}: styles must be 1 to {_MAX_STYLES} distinct names")
    names = meta["skeleton"].get("names") if isinstance(meta["skeleton"], dict) else None
    if not isinstance(names, (list, tuple)) or not 2 <= len(names) <= _MAX_JOINTS:
        raise WeightsError(f"{name}: the skeleton must have 2 to {_MAX_JOINTS} joints")
    stats = meta["melody_stats"]
    if not isinstance(stats, dict):
        raise WeightsError(f"{name}: melody_stats is not an object")
    for st in styles:
        v = stats.get(st)
        if not isinstance(v, dict) or not _number_in(v.get("mean"), -1e6, 1e6) or not _number_in(v.get("std"), 0, 1e6):
            raise WeightsError(f"{name}: melody statistics of {st!r} need a finite mean and std")
    sampling = meta.get("sampling", {})
    if not isinstance(sampling, dict):
        raise WeightsError(f"{name}: sampling is not an object")
    for key, (lo, hi), what in SAMPLING_MAPS:
        v = sampling.get(key, {})
        if not isinstance(v, dict) or not set(v) <= set(styles) or not all(_number_in(x, lo, hi) for x in v.values()):
            raise WeightsError(f"{name}: sampling {key} must map styles to {what} from {lo:g} to {hi:g}")


def validate(tensors, meta, name="weights"):
    for k in _META_KEYS:
        if k not in meta:
            raise WeightsError(f"{name}: meta lacks {k!r}")
    if meta["format_version"] != FORMAT_VERSION:
        raise WeightsError(f"{name}: format version {meta['format_version']!r}, this add-on reads {FORMAT_VERSION}")
    cfg = meta["config"]
    check_limits(meta, name)
    try:
        J = len(meta["skeleton"]["names"])
        D = layout(J)["size"]
        shapes = expected_shapes(cfg, D, len(meta["styles"]))
    except (KeyError, TypeError, ValueError) as e:
        raise WeightsError(f"{name}: meta is incomplete ({e!r})") from None
    if meta["feature_layout"] != layout(J):
        raise WeightsError(f"{name}: feature layout differs from this add-on's")
    if "control_channels" in meta and meta["control_channels"] != control_channels(cfg, meta["styles"]):
        raise WeightsError(f"{name}: control channels {str(meta['control_channels'])[:120]} are not the ones "
                           "its config gives; this add-on cannot feed them")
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
    check_archive(path)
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


def check_archive(path):
    """Refuse a zip whose members unpack past _MAX_UNPACKED (a zip bomb), or whose .npy headers
    claim more data than their members hold, before numpy unpacks or allocates anything."""
    try:
        with zipfile.ZipFile(path) as zf:
            infos = zf.infolist()
            if len(infos) > _MAX_MEMBERS:
                raise WeightsError(f"{path}: {len(infos)} members; a weights file has at most {_MAX_MEMBERS}")
            unpacked = sum(i.file_size for i in infos)
            if unpacked > _MAX_UNPACKED:
                raise WeightsError(f"{path}: unpacks to {unpacked / 2**20:.0f} MB; a weights file unpacks to at "
                                   f"most {_MAX_UNPACKED // 2**20} MB")
            for info in infos:
                with zf.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    read_header = {(1, 0): np.lib.format.read_array_header_1_0,
                                   (2, 0): np.lib.format.read_array_header_2_0}.get(version)
                    if read_header is None:
                        raise WeightsError(f"{path}: member {info.filename!r} is .npy version {version}")
                    shape, _, dtype = read_header(f, max_header_size=10000)
                    need = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
                    if dtype.hasobject or need > info.file_size:
                        raise WeightsError(f"{path}: member {info.filename!r} claims {need} bytes of "
                                           f"{dtype} in {info.file_size}")
    except WeightsError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, RuntimeError, NotImplementedError, TypeError,
            OverflowError, SyntaxError, tokenize.TokenError) as e:
        raise WeightsError(f"{path}: unreadable weights file ({type(e).__name__}: {e})") from None


def save(path, tensors, meta):
    validate(tensors, meta, path)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    arrays = {k: np.asarray(v) for k, v in tensors.items()}
    with atomic_write(path, "wb") as f:        # a rewrite in place (calibrate.py) never leaves half a file
        np.savez_compressed(f, meta=np.array(json.dumps(meta, allow_nan=False)), **arrays)
