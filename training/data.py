"""Training data: every source in ../shared/data onto the one dance skeleton, at the model rate.

Path per kind of source (one for all): joint positions -> core.skeleton.solve_rotations.
 - Tang 2018 has positions only, so it must take this path.
 - The two BVH rigs (CMU modern on the iClone CC rig, CMU salsa on a Daz-style rig) have different
   rest poses and proportions (the salsa rig is 1.3 m tall). Their FK positions go through the same
   solver, so every source lands on one rest pose and one set of bone lengths with one definition
   of each joint's twist; a per-rig rotation retarget would need a hand-made rest alignment per rig.
Each sequence: landmarks (m, Y-up) -> low-passed and resampled to the model fps -> floor at y=0 -> rotations ->
root scaled by leg length -> features, contacts, dance melody line; plus its mirror.
Derived arrays are cached under cache/ (git-ignored).
"""
import gzip
import hashlib
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from dance_synth_addon.core import bvh, features, melody, quat  # noqa: E402
from dance_synth_addon.core.errors import BVHError, DataError  # noqa: E402
from dance_synth_addon.core.skeleton import JOINT_NAMES, Skeleton, solve_rotations, fk, tip_positions  # noqa: E402

DATA_DIR = os.environ.get("DANCE_DATA", os.path.join(ROOT, "..", "shared", "data"))
CACHE_DIR = os.path.join(ROOT, "cache")

STYLES = ("waltz", "rumba", "chacha", "tango", "modern", "salsa")
TANG_STYLE = {"W": "waltz", "R": "rumba", "C": "chacha", "T": "tango"}
# Validation: whole sequences, by song (waltz W_22/W_23/W_33 share one song) or by take.
VALIDATION = {"DANCE_W_22", "DANCE_W_23", "DANCE_W_33", "DANCE_C_9", "DANCE_R_8",
              "005_19", "005_20", "60_14", "61_14"}


class Sequence:
    def __init__(self, name, style, source, landmarks, fps, song=None):
        self.name, self.style, self.source = name, style, source
        self.landmarks, self.fps, self.song = landmarks, fps, song


# ---- readers --------------------------------------------------------------------------------

def _check_finite(arr, path):
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{path}: contains NaN or infinite values")


def read_tang(folder):
    """One Tang 2018 folder -> Sequence (landmarks in metres). Decides left/right from the data."""
    path = os.path.join(folder, "skeletons.json.gz")
    if not os.path.exists(path):
        path = os.path.join(folder, "skeletons.json")
    opener = gzip.open if path.endswith(".gz") else open
    try:
        with opener(path, "rt") as f:
            d = json.load(f)
    except (OSError, EOFError, ValueError) as e:
        raise DataError(f"{path}: unreadable JSON ({e})") from None
    for key in ("skeletons", "center"):
        if key not in d:
            raise DataError(f"{path}: missing key {key!r}")
    try:
        s = np.asarray(d["skeletons"], dtype=np.float64)
        c = np.asarray(d["center"], dtype=np.float64)
    except (ValueError, TypeError):
        raise DataError(f"{path}: 'skeletons'/'center' are not numeric arrays") from None
    if s.ndim != 3 or s.shape[1:] != (23, 3) or c.shape != (s.shape[0], 3):
        raise DataError(f"{path}: expected skeletons (N, 23, 3) and center (N, 3), got {s.shape} and {c.shape}")
    _check_finite(s, path)
    _check_finite(c, path)
    w = (s + c[:, None]) / 100.0  # cm -> m
    name = os.path.basename(folder.rstrip("/"))
    A = dict(sh=3, el=4, wr=5, hand=6, extra=22, hip=7, knee=8, ank=9, f1=10, f2=11)
    B = dict(sh=12, el=13, wr=14, hand=15, extra=21, hip=16, knee=17, ank=18, f1=19, f2=20)
    # Which foot point is the toe: the one farther from the ankle.
    for side in (A, B):
        d1 = np.linalg.norm(w[:, side["f1"]] - w[:, side["ank"]], axis=-1).mean()
        d2 = np.linalg.norm(w[:, side["f2"]] - w[:, side["ank"]], axis=-1).mean()
        side["toe"], side["heel"] = (side["f1"], side["f2"]) if d1 > d2 else (side["f2"], side["f1"])
    # Left/right: with Y up, forward = cross(left - right, up); the feet point forward.
    up = np.array([0.0, 1.0, 0.0])
    fwd_if_A_left = np.cross(w[:, A["hip"]] - w[:, B["hip"]], up)
    toes_fwd = (w[:, A["toe"]] - w[:, A["heel"]]) + (w[:, B["toe"]] - w[:, B["heel"]])
    a_is_left = float(np.mean(np.sum(fwd_if_A_left * toes_fwd, axis=-1))) > 0
    L, R = (A, B) if a_is_left else (B, A)
    lm = {}
    lm["Hips"] = 0.5 * (w[:, L["hip"]] + w[:, R["hip"]])
    neck = 0.5 * (w[:, L["sh"]] + w[:, R["sh"]])
    lm["Spine"] = w[:, 2]
    lm["Chest"] = 0.5 * (w[:, 2] + neck)
    lm["Neck"] = neck
    head_mid = 0.5 * (w[:, 0] + w[:, 1])
    lm["Head"] = neck + 0.4 * (head_mid - neck)
    lm["HeadTip"] = head_mid
    for side, S in (("Left", L), ("Right", R)):
        lm[side + "Shoulder"] = neck
        lm[side + "Arm"] = w[:, S["sh"]]
        lm[side + "ForeArm"] = w[:, S["el"]]
        lm[side + "Hand"] = w[:, S["wr"]]
        lm[side + "HandTip"] = w[:, S["hand"]]
        lm[side + "HandSide"] = w[:, S["extra"]]
        lm[side + "UpLeg"] = w[:, S["hip"]]
        lm[side + "Leg"] = w[:, S["knee"]]
        lm[side + "Foot"] = w[:, S["ank"]]
        lm[side + "Toe"] = w[:, S["toe"]]
        fdir = w[:, S["toe"]] - w[:, S["heel"]]
        lm[side + "ToeTip"] = w[:, S["toe"]] + 0.05 * fdir / np.maximum(np.linalg.norm(fdir, axis=-1, keepdims=True), 1e-6)
    style = TANG_STYLE[name.split("_")[1]]
    cfg = os.path.join(folder, "config.json")
    song = None
    if os.path.exists(cfg):
        try:
            with open(cfg) as f:
                c = json.load(f)
            song = f"{c['start_position']}-{c['end_position']}"
        except (OSError, ValueError, KeyError):
            song = None
    seq = Sequence(name, style, "tang2018", lm, 25.0, song)
    seq.a_is_left = a_is_left
    return seq


_CC = {"Hips": "CC_Base_Pelvis", "Spine": "CC_Base_Waist", "Chest": "CC_Base_Spine02",
       "Neck": "CC_Base_NeckTwist01", "Head": "CC_Base_Head"}
for _s, _c in (("Left", "L"), ("Right", "R")):
    _CC.update({_s + "Shoulder": f"CC_Base_{_c}_Clavicle", _s + "Arm": f"CC_Base_{_c}_Upperarm",
                _s + "ForeArm": f"CC_Base_{_c}_Forearm", _s + "Hand": f"CC_Base_{_c}_Hand",
                _s + "HandTip": f"CC_Base_{_c}_Mid1", _s + "Index": f"CC_Base_{_c}_Index1",
                _s + "Pinky": f"CC_Base_{_c}_Pinky1",
                _s + "UpLeg": f"CC_Base_{_c}_Thigh", _s + "Leg": f"CC_Base_{_c}_Calf",
                _s + "Foot": f"CC_Base_{_c}_Foot", _s + "Toe": f"CC_Base_{_c}_ToeBase",
                _s + "ToeTip": f"CC_Base_{_c}_MidToe1"})
_DAZ = {"Hips": "hip", "Spine": "abdomen", "Chest": "chest", "Neck": "neck", "Head": "head"}
for _s, _c in (("Left", "l"), ("Right", "r")):
    _DAZ.update({_s + "Shoulder": f"{_c}Collar", _s + "Arm": f"{_c}Shldr", _s + "ForeArm": f"{_c}ForeArm",
                 _s + "Hand": f"{_c}Hand", _s + "HandTip": f"{_c}Mid1", _s + "Index": f"{_c}Index1",
                 _s + "Pinky": f"{_c}Pinky1", _s + "UpLeg": f"{_c}Thigh", _s + "Leg": f"{_c}Shin",
                 _s + "Foot": f"{_c}Foot"})


def _bvh_landmarks(data, names_map, unit, path):
    pos, rot = data.fk()
    idx = {n: i for i, n in enumerate(data.names)}
    missing = [v for v in names_map.values() if v not in idx]
    if missing:
        raise DataError(f"{path}: BVH lacks joints {missing[:5]}")
    P = lambda k: pos[:, idx[names_map[k]]] * unit  # noqa: E731
    lm = {k: P(k) for k in JOINT_NAMES if k in names_map}
    head = idx[names_map["Head"]]
    lm["HeadTip"] = lm["Head"] + quat.rotate(rot[:, head], np.broadcast_to([0.0, 0.15, 0.0], lm["Head"].shape))
    for side in ("Left", "Right"):
        lm[side + "HandTip"] = P(side + "HandTip")
        lm[side + "HandSide"] = lm[side + "Hand"] + (P(side + "Index") - P(side + "Pinky"))
        if side + "Toe" not in names_map:  # the Daz rig has no toe joint: its foot end site is the toe
            fj = idx[names_map[side + "Foot"]]
            end = np.asarray(data.end_sites.get(data.names[fj], [0.0, -0.05, 0.12]))
            lm[side + "Toe"] = (pos[:, fj] + quat.rotate(rot[:, fj], np.broadcast_to(end, (len(pos), 3)))) * unit
            lm[side + "ToeTip"] = lm[side + "Toe"] + 0.05 * toe_direction(lm[side + "Toe"] - lm[side + "Foot"])
        else:
            lm[side + "ToeTip"] = P(side + "ToeTip")
    return lm


STEEP_FOOT_COS = 0.5     # a foot steeper than 60 degrees: its toes turn down with it


def toe_direction(foot):
    """(T, 3) ankle-to-ball vectors -> unit toe directions for a rig with no toe joint: level
    (toes flat) while the foot is within 60 degrees of level, turning down with a steeper foot to
    its own direction when vertical. Always level, the toes of a foot pointing down flipped by up
    to 177 degrees in one frame as its small level part crossed zero (CMU salsa: 12-37 such frames
    a take for a follow's left foot)."""
    n = np.maximum(np.linalg.norm(foot, axis=-1, keepdims=True), 1e-9)
    level = foot * np.array([1.0, 0.0, 1.0])
    h = np.linalg.norm(level, axis=-1, keepdims=True)
    w = np.clip(h / n / STEEP_FOOT_COS, 0.0, 1.0)
    d = w * level / np.maximum(h, 1e-9) + (1.0 - w) * foot / n
    return d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)


def read_cmu_bvh(path, style, names_map, unit):
    try:
        data = bvh.read(path)
    except BVHError as e:
        raise DataError(str(e)) from None
    lm = _bvh_landmarks(data, names_map, unit, path)
    name = os.path.basename(path).split(".")[0].replace("_scaled", "")
    return Sequence(name, style, "cmu_salsa" if style == "salsa" else "cmu_dance", lm, data.fps, song=name.split("_")[-1])


def list_sources(data_dir=DATA_DIR):
    """(kind, path) for every training sequence in the data folder."""
    out = []
    tang = os.path.join(data_dir, "tang2018")
    if os.path.isdir(tang):
        for n in sorted(os.listdir(tang)):
            if n.startswith("DANCE_"):
                out.append(("tang", os.path.join(tang, n)))
    d = os.path.join(data_dir, "cmu_dance")
    if os.path.isdir(d):
        out += [("modern", os.path.join(d, n)) for n in sorted(os.listdir(d)) if ".bvh" in n]
    for sub in ("60", "61"):
        d = os.path.join(data_dir, "cmu_salsa", sub)
        if os.path.isdir(d):
            out += [("salsa", os.path.join(d, n)) for n in sorted(os.listdir(d)) if ".bvh" in n]
    return out


def read_source(kind, path):
    if kind == "tang":
        return read_tang(path)
    if kind == "modern":
        return read_cmu_bvh(path, "modern", _CC, 0.01)
    if kind == "salsa":
        return read_cmu_bvh(path, "salsa", _DAZ, 1.0)
    raise ValueError(kind)


# ---- onto the dance skeleton ------------------------------------------------------------------

ANTIALIAS_HZ = 12.0    # low-pass before taking fewer frames: under the 30 fps model's 15 Hz Nyquist


def antialias(x, fps_in, fps_out, cutoff_hz=ANTIALIAS_HZ):
    """x (T, ...) low-passed along time (zero-phase Butterworth, order 4 each way) before sampling it
    at fps_out < fps_in. Without it the mocap's marker noise above 15 Hz folds into the model's band
    (CMU modern at 60 fps: 13 % of the hips' velocity power is at 15-30 Hz; taken every other frame
    its mean acceleration is 3.5 m/s^2, low-passed first 2.5)."""
    from scipy.signal import butter, sosfiltfilt
    cutoff = min(cutoff_hz, 0.4 * fps_out)
    if fps_in <= fps_out * 1.01 or cutoff >= 0.5 * fps_in:
        return x
    sos = butter(4, cutoff, fs=fps_in, output="sos")
    return sosfiltfilt(sos, x, axis=0) if len(x) > 3 * (2 * len(sos) + 1) else x


def resample(lm, fps_in, fps_out):
    """Landmarks {name: (T, 3)} at fps_in -> at fps_out (low-passed first when that is fewer frames;
    linear interpolation between frames)."""
    T = next(iter(lm.values())).shape[0]
    if abs(fps_in - fps_out) < 1e-6:
        return lm
    lm = {k: antialias(v, fps_in, fps_out) for k, v in lm.items()}
    t = np.arange(0.0, (T - 1) / fps_in + 1e-9, 1.0 / fps_out) * fps_in
    i0 = np.minimum(np.floor(t).astype(int), T - 1)
    i1 = np.minimum(i0 + 1, T - 1)
    a = (t - i0)[:, None]
    return {k: v[i0] * (1 - a) + v[i1] * a for k, v in lm.items()}


_LENGTH_BONES = {  # bone name -> (from landmark, to landmark)
    "Spine": ("Hips", "Spine"), "Chest": ("Spine", "Chest"), "Neck": ("Chest", "Neck"), "Head": ("Neck", "Head"),
    "LeftShoulder": ("Chest", "Neck"), "LeftArm": ("LeftShoulder", "LeftArm"),
    "LeftForeArm": ("LeftArm", "LeftForeArm"), "LeftHand": ("LeftForeArm", "LeftHand"),
    "LeftUpLeg": ("Hips", "LeftUpLeg"), "LeftLeg": ("LeftUpLeg", "LeftLeg"),
    "LeftFoot": ("LeftLeg", "LeftFoot"), "LeftToe": ("LeftFoot", "LeftToe"),
}


def measure_lengths(lm):
    """Median bone lengths (m) of one sequence, left/right averaged."""
    out = {}
    for b, (a, c) in _LENGTH_BONES.items():
        vals = [np.median(np.linalg.norm(lm[c] - lm[a], axis=-1))]
        if b.startswith("Left"):
            a2, c2 = (x.replace("Left", "Right") for x in (a, c))
            vals.append(np.median(np.linalg.norm(lm[c2] - lm[a2], axis=-1)))
        out[b] = float(np.mean(vals))
    for b in list(out):
        if b.startswith("Left"):
            out[b.replace("Left", "Right")] = out[b]
    return out


def mean_skeleton(seqs):
    """The data's mean body: per-source mean of bone lengths, then the mean over sources."""
    per_source = {}
    for s in seqs:
        per_source.setdefault(s.source, []).append(measure_lengths(s.landmarks))
    lengths = {}
    for b in per_source[next(iter(per_source))][0]:
        lengths[b] = float(np.mean([np.mean([d[b] for d in v]) for v in per_source.values()]))
    return Skeleton.from_lengths(lengths), per_source


def foot_points(skel, pos, grot):
    """(T, 2, 3, 3) from FK's (pos, grot): per foot (left, right) its ankle, ball (toe joint) and
    toe tip (the toe's end site)."""
    tips = tip_positions(skel, pos, grot)
    return np.stack([np.stack([pos[:, skel.index[side + "Foot"]], pos[:, skel.index[side + "Toe"]], tips[side + "Toe"]],
                              axis=1) for side in ("Left", "Right")], axis=1)


def lowest_foot_point(skel, pos, grot):
    """(T,) the lowest of both feet's ankle, ball and toe tip (foot_points)."""
    return foot_points(skel, pos, grot)[..., 1].min(axis=(1, 2))


def floor_estimate(lows, fps, window_s=4.0):
    """Slowly varying floor height (T,) from the per-frame lowest foot point: a rolling 10th
    percentile over `window_s`, smoothed. Tang 2018 drifts vertically by up to 0.2 m within a take."""
    T = len(lows)
    half = int(window_s * fps / 2)
    centers = np.arange(0, T, max(1, int(fps / 2)))
    vals = np.array([np.percentile(lows[max(0, c - half):c + half + 1], 10.0) for c in centers])
    floor = np.interp(np.arange(T), centers, vals)
    return melody.gaussian_smooth(floor, fps)


def to_skeleton(seq, skel, fps):
    """Sequence -> dict of arrays on `skel` at `fps`: rot (T,J,4), root (T,3), feats, contacts, melody."""
    lm = resample(seq.landmarks, seq.fps, fps)
    src_leg = np.median(np.linalg.norm(lm["LeftLeg"] - lm["LeftUpLeg"], axis=-1)
                        + np.linalg.norm(lm["LeftFoot"] - lm["LeftLeg"], axis=-1))
    scale = skel.leg_length() / src_leg
    rot, root = solve_rotations(skel, lm)
    root = root * scale
    root[:, [0, 2]] -= root[0, [0, 2]]
    pos, grot = fk(skel, rot, root)
    # the floor under the soles: the lowest of ankles, balls and toe tips (the balls sit 2 cm over
    # the tips; a floor 2 cm under the balls left planted feet 1.5-2.5 cm over it)
    lows = lowest_foot_point(skel, pos, grot)
    root[:, 1] -= floor_estimate(lows, fps)
    pos, _ = fk(skel, rot, root)
    # FK check against the (scaled, floored) input: directions are exact, lengths are the mean body's.
    lm_scaled = {k: v * scale for k, v in lm.items()}
    off = root[0] - lm_scaled["Hips"][0]
    err = np.mean([np.linalg.norm(pos[:, j] - (lm_scaled[n] + off), axis=-1).mean() for j, n in enumerate(skel.names)])
    # Solver fidelity alone: the same solve on the sequence's own (median) bone lengths.
    own = Skeleton.from_lengths(measure_lengths(lm))
    rot_own, root_own = solve_rotations(own, lm)
    pos_own, _ = fk(own, rot_own, root_own)
    err_own = np.mean([np.linalg.norm(pos_own[:, j] - lm[n], axis=-1).mean() for j, n in enumerate(own.names)])
    return {"rot": rot, "root": root, "pos": pos, "fk_error_m": float(err), "fk_error_own_m": float(err_own),
            "scale": float(scale)}


GLITCH_SPEED = 5.0      # a first frame this many times the take's median speed is not dance ...
GLITCH_MAX_S = 0.25     # ... and is cut up to where the take first slows to its median, at most this long


def trim_glitched_start(lm, fps):
    """Landmarks {name: (T, 3)} without a glitched start. Every CMU salsa take opens with its arms
    swinging in from another pose: a hand at 17-27 m/s over the first 3-4 frames at 120 fps, 6-14x
    the take's median fastest-joint speed (every other take here opens at 0.1-1.9x). Kept, it
    was one frame at 30 fps whose spike the smoothed melody line spread over its first 10 frames
    (2-3x the line's median), and every window holding it."""
    v = np.stack([np.linalg.norm(np.diff(x, axis=0), axis=-1) for x in lm.values()], axis=1).max(axis=1) * fps
    if len(v) < 2 or v[0] <= GLITCH_SPEED * np.median(v):
        return lm
    cut = int(np.argmax(v <= np.median(v)))
    if cut == 0 or cut > GLITCH_MAX_S * fps:
        return lm
    return {k: x[cut:] for k, x in lm.items()}


def build_dataset(fps=30.0, data_dir=DATA_DIR, log=print):
    """Read everything, solve, encode. Returns (skel, list of sequence dicts, summary, skipped)."""
    seqs, skipped = [], []
    for kind, path in list_sources(data_dir):
        try:
            s = read_source(kind, path)
        except DataError as e:
            skipped.append((path, str(e)))
            log(f"SKIP {path}: {e}")
            continue
        s.landmarks = trim_glitched_start(s.landmarks, s.fps)
        T = next(iter(s.landmarks.values())).shape[0]
        if T / s.fps * fps < 60:
            skipped.append((path, f"only {T} frames, shorter than 2 s"))
            log(f"SKIP {path}: too short ({T} frames)")
            continue
        seqs.append(s)
    skel, per_source = mean_skeleton(seqs)
    out = []
    for s in seqs:
        m = to_skeleton(s, skel, fps)
        for mirrored in (False, True):
            rot, root = (m["rot"], m["root"]) if not mirrored else features.mirror_motion(skel, m["rot"], m["root"])
            x = features.encode(skel, rot, root, fps)
            line = melody.motion_melody_line(skel, rot, root, fps)
            out.append({"name": s.name + ("~m" if mirrored else ""), "style": s.style, "source": s.source,
                        "valid": s.name in VALIDATION, "features": x.astype(np.float32),
                        "melody": line.astype(np.float32), "fk_error_m": m["fk_error_m"],
                        "fk_error_own_m": m["fk_error_own_m"],
                        "song": s.song, "mirrored": mirrored})
        log(f"{s.name:12s} {s.style:7s} {len(x):6d} frames  fk err {100 * m['fk_error_own_m']:.2f} cm own body,"
            f" {100 * m['fk_error_m']:.2f} cm mean body"
            + (f"  (Tang side A is {'left' if s.a_is_left else 'right'})" if hasattr(s, "a_is_left") else ""))
    summary = {
        "fps": fps,
        "sequences": len(seqs), "skipped": skipped,
        "frames_per_style": {st: int(sum(len(d["features"]) for d in out if d["style"] == st and not d["mirrored"]))
                             for st in STYLES},
        "validation": sorted(VALIDATION),
        "fk_error_cm_per_source": {src: {
            "own_body": float(100 * np.mean([d["fk_error_own_m"] for d in out if d["source"] == src])),
            "mean_body": float(100 * np.mean([d["fk_error_m"] for d in out if d["source"] == src]))}
            for src in sorted({d["source"] for d in out})},
        "sources": {"tang2018": "Tang, Jia, Mao 2018 (no license stated: research use)",
                    "cmu_dance": "CMU mocap subject 5 via IClone-CMU-Mocap (free with acknowledgment)",
                    "cmu_salsa": "CMU mocap subjects 60/61 (free with acknowledgment)"},
    }
    return skel, out, summary


def cache_path(fps):
    h = hashlib.sha1(open(__file__, "rb").read()).hexdigest()[:8]
    return os.path.join(CACHE_DIR, f"dataset_{int(fps)}fps_{h}.npz")


def load_dataset(fps=30.0, data_dir=DATA_DIR, log=print):
    """Cached build_dataset (the cache key includes this file's hash)."""
    path = cache_path(fps)
    if os.path.exists(path) and data_dir == DATA_DIR:
        z = np.load(path, allow_pickle=False)
        meta = json.loads(str(z["meta"]))
        skel = Skeleton.from_dict(meta["skeleton"])
        seqs = []
        for i, info in enumerate(meta["seqs"]):
            d = dict(info)
            d["features"] = z[f"f{i}"]
            d["melody"] = z[f"m{i}"]
            seqs.append(d)
        return skel, seqs, meta["summary"]
    skel, seqs, summary = build_dataset(fps, data_dir, log)
    if data_dir == DATA_DIR:
        os.makedirs(CACHE_DIR, exist_ok=True)
        arrays = {}
        infos = []
        for i, d in enumerate(seqs):
            arrays[f"f{i}"] = d["features"]
            arrays[f"m{i}"] = d["melody"]
            infos.append({k: v for k, v in d.items() if k not in ("features", "melody")})
        meta = {"skeleton": skel.to_dict(), "seqs": infos, "summary": summary}
        np.savez(path, meta=json.dumps(meta), **arrays)
    return skel, seqs, summary


def tang_song_audio(song, data_dir=DATA_DIR):
    """The first Tang folder whose audio is `song` ("start-end" on the audio timeline)
    -> (folder, mp3 path, dance start in seconds) or None."""
    root = os.path.join(data_dir, "tang2018")
    for folder in sorted(os.listdir(root)):
        cfgp, mp3 = os.path.join(root, folder, "config.json"), os.path.join(root, folder, "audio.mp3")
        if os.path.exists(mp3) and os.path.exists(cfgp):
            with open(cfgp) as f:
                c = json.load(f)
            if f"{c['start_position']}-{c['end_position']}" == song:
                return folder, mp3, c["start_position"] / 25.0
    return None


def tang_songs(seqs, valid, sr=22050, from_dance_start=True, data_dir=DATA_DIR):
    """The Tang songs that have audio, each decoded once (mono, at sr): those of the validation
    dances (valid=True) or those danced only in the training split (valid=False), by folder name
    -> [(song id, folder, samples)], the samples from where the dance starts or the whole song."""
    import librosa
    held = {d["song"] for d in seqs if d["valid"] and d["song"] is not None}
    train = {d["song"] for d in seqs if not d["valid"] and d["source"] == "tang2018" and d["song"] is not None}
    found = [(song, tang_song_audio(song, data_dir)) for song in (held if valid else train - held)]
    out = []
    for song, (folder, path, start) in sorted(((s, f) for s, f in found if f is not None), key=lambda x: x[1][0]):
        y, _ = librosa.load(path, sr=sr, mono=True)
        out.append((song, folder, y[int(start * sr):] if from_dance_start else y))
    return out


def dances(seqs, style, valid):
    """The style's recorded dances (not the mirrored copies), validation ones or training ones."""
    return [d for d in seqs if d["style"] == style and bool(d["valid"]) == valid and not d["mirrored"]]


def melody_stats(seqs, styles=STYLES):
    """Per style: mean, std, 5th/95th percentile and the percentiles at melody.QUANTILE_LEVELS
    (what melody.match_to_style maps music onto) of the dance melody line (training split)."""
    out = {}
    for st in styles:
        v = np.concatenate([d["melody"] for d in seqs if d["style"] == st and not d["valid"]] or [np.zeros(1)])
        out[st] = {"mean": float(v.mean()), "std": float(v.std()), "p05": float(np.percentile(v, 5)),
                   "p95": float(np.percentile(v, 95)),
                   "quantiles": [float(q) for q in np.percentile(v, melody.QUANTILE_LEVELS)]}
    return out


if __name__ == "__main__":
    import time
    t0 = time.time()
    skel, seqs, summary = load_dataset()
    print(json.dumps({k: v for k, v in summary.items() if k != "skipped"}, indent=1))
    print("skipped:", summary["skipped"])
    print(f"{len(seqs)} sequences (with mirrors) in {time.time() - t0:.1f} s")
