"""Bone maps (dance joint -> rig bone): presets as JSON data files, auto-detection from a rig's
bone names, fuzzy matching as the fallback, and user maps saved/loaded as JSON."""
import json
import os
import re

from . import outputs
from .errors import InputError
from .skeleton import JOINT_NAMES

PRESET_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "bonemaps")
REQUIRED = ("Hips", "LeftArm", "LeftForeArm", "LeftHand", "RightArm", "RightForeArm", "RightHand",
            "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot")
# words that name each joint (side removed) in common rigs, most specific first
_SYNONYMS = {
    "Hips": ("hips", "hip", "pelvis", "root"), "Spine": ("spine", "abdomen", "lowerback", "waist", "spine01"),
    "Chest": ("chest", "spine2", "spine02", "upperchest", "spine1"), "Neck": ("neck", "neck1", "necktwist01"),
    "Head": ("head",), "Shoulder": ("shoulder", "clavicle", "collar"),
    "Arm": ("upperarm", "arm", "shldr"), "ForeArm": ("forearm", "lowerarm", "elbow"),
    "Hand": ("hand", "wrist"), "UpLeg": ("upleg", "thigh", "upperleg"), "Leg": ("leg", "shin", "calf", "knee", "lowerleg"),
    "Foot": ("foot", "ankle"), "Toe": ("toebase", "toe", "ball"),
}


def load_presets(folder=PRESET_DIR):
    out = {}
    for f in sorted(os.listdir(folder)):
        if f.endswith(".json"):
            p = load_map_file(os.path.join(folder, f))
            out[p["name"]] = p
    return out


MAX_MAP_BYTES = 1024 * 1024    # a map of a few hundred bones is a few KB


def load_map_file(path):
    """A bone map JSON: {"name": str, "map": {dance joint: rig bone}} -> dict (validated)."""
    try:
        if os.path.getsize(path) > MAX_MAP_BYTES:
            raise InputError(f"{path}: larger than {MAX_MAP_BYTES // 1024} KB, not a bone map")
        with open(path, encoding="utf-8") as f:
            d = json.load(f)
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: not a readable bone map ({e})") from None
    except RecursionError:   # json nests by recursion: a deeply nested file is not a bone map
        raise InputError(f"{path}: not a bone map (nested too deeply)") from None
    if not isinstance(d, dict) or not isinstance(d.get("map"), dict):
        raise InputError(f"{path}: a bone map needs a 'map' object of dance joint -> rig bone")
    bad = [k for k in d["map"] if k not in JOINT_NAMES]
    if bad:
        raise InputError(f"{path}: unknown dance joints {bad[:5]}; valid: {', '.join(JOINT_NAMES)}")
    if not all(isinstance(v, str) or (isinstance(v, list) and v and all(isinstance(x, str) for x in v))
               for v in d["map"].values()):
        raise InputError(f"{path}: rig bone names must be strings (or, in a preset, lists of alternatives)")
    props = d.setdefault("properties", {})
    if not isinstance(props, dict) or not all(
            isinstance(b, str) and isinstance(kv, dict) and all(isinstance(k, str) and isinstance(v, (int, float))
                                                                 for k, v in kv.items()) for b, kv in props.items()):
        raise InputError(f"{path}: 'properties' must map rig bone -> {{custom property: number}}")
    rest = d.setdefault("rest", [])
    if not isinstance(rest, list) or not all(isinstance(x, str) for x in rest):
        raise InputError(f"{path}: 'rest' must be a list of bone name patterns")
    parents = d.setdefault("parents", {})
    if not isinstance(parents, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in parents.items()):
        raise InputError(f"{path}: 'parents' must map rig bone -> the rig bone it follows")
    d.setdefault("name", os.path.splitext(os.path.basename(path))[0])
    return d


def save_map_file(path, name, mapping):
    try:
        with outputs.atomic_write(path) as f:
            json.dump({"name": name, "map": {k: v for k, v in mapping.items() if v}}, f, indent=1)
    except OSError as e:
        raise InputError(f"{path}: {e.strerror}") from None


def _split_side(name):
    """'mixamorig:LeftUpLeg' / 'thigh.L' / 'l_thigh' / 'DEF-thigh.L' -> ('Left', 'upleg'-ish stem)."""
    n = re.sub(r"^(mixamorig\d*:|def-|org-|mch-|cc_base_|bip\d*\s*)", "", name, flags=re.I)
    side = None
    m = re.search(r"([._\- ]?)(l|r|left|right)$", n, flags=re.I)
    if m and (m.group(1) or len(m.group(2)) > 1):
        side = "Left" if m.group(2).lower().startswith("l") else "Right"
        n = n[: m.start()]
    else:
        m = re.match(r"^(left|right|l(?=[A-Z_.\-])|r(?=[A-Z_.\-]))[_.\- ]?", n, flags=re.I)
        if m:
            side = "Left" if m.group(1).lower().startswith("l") else "Right"
            n = n[m.end():]
    stem = re.sub(r"[^a-z0-9]", "", n.lower())
    return side, stem


def fuzzy_map(bone_names):
    """Best-effort map from a rig's bone names: side markers (.L, _l, Left, left_) and prefixes
    (mixamorig:, DEF-, ...) understood; synonyms tried in order, exact stems first, then stems
    with a trailing number (spine01 -> spine)."""
    parsed = [(b,) + _split_side(b) for b in bone_names]
    out, used = {}, set()
    for exact in (True, False):
        for joint in JOINT_NAMES:
            if joint in out:
                continue
            side = "Left" if joint.startswith("Left") else ("Right" if joint.startswith("Right") else None)
            key = joint[len(side):] if side else joint
            for syn in _SYNONYMS[key]:
                hit = next((b for b, s, stem in parsed if s == side and b not in used
                            and (stem == syn if exact else re.sub(r"\d+$", "", stem) == syn)), None)
                if hit:
                    out[joint] = hit
                    used.add(hit)
                    break
    return out


def resolve(preset_map, bone_names):
    """A preset's map on one rig: each dance joint -> the first of its names (a name, or a list of
    alternatives across rig versions: toe_fk.L / toe.L) that the rig has; joints it lacks are left out."""
    names = set(bone_names)
    out = {}
    for j, v in preset_map.items():
        hit = next((b for b in ([v] if isinstance(v, str) else v) if b in names), None)
        if hit is not None:
            out[j] = hit
    return out


def rig_extras(bone_names, presets=None):
    """What the presets know about a rig beyond names: custom properties the retarget keys (Rigify's
    IK/FK switch) and the bone each control follows when constraints, not the hierarchy, move it.
    Taken from every preset that maps this rig's required bones, entry by entry for the bones the rig
    has (an older rig missing one control keeps the others' settings).
    -> ({bone: {property: value}}, {bone: parent})"""
    names = set(bone_names)
    props, parents = {}, {}
    for p in (presets or load_presets()).values():
        if not all(j in resolve(p["map"], names) for j in REQUIRED):
            continue
        for b, kv in (p.get("properties") or {}).items():
            if b in names:
                props.setdefault(b, {}).update(kv)
        for b, v in (p.get("parents") or {}).items():
            b, v = resolve({0: b}, names).get(0), resolve({0: v}, names).get(0)
            if b is not None and v is not None:
                parents[b] = v
    return props, parents


def rest_controls(bone_names, presets=None):
    """Bones a matching preset asks to key at rest in a new take ("rest": glob patterns, e.g. Rigify's
    tweak controls, which stretch the deform bones when a file leaves them posed); mechanism and
    deform bones (MCH-, ORG-, DEF-) never."""
    import fnmatch
    out = []
    for p in (presets or load_presets()).values():
        pats = p.get("rest") or []
        if pats and all(j in resolve(p["map"], bone_names) for j in REQUIRED):
            out += [b for b in bone_names if not b.startswith(("MCH-", "ORG-", "DEF-"))
                    and any(fnmatch.fnmatchcase(b, pat) for pat in pats)]
    return sorted(set(out))


def detect(bone_names, presets=None):
    """-> (preset name or 'fuzzy', mapping): of the presets whose required bones the rig all has, the
    one that maps most dance joints (ties: the one whose names are most present); else fuzzy matching."""
    presets = presets or load_presets()
    best, score = None, (0, 0.0)
    for pname, p in presets.items():
        m = resolve(p["map"], bone_names)
        if not all(j in m for j in REQUIRED):
            continue
        s = (len(m), len(m) / max(1, len(p["map"])))
        if s > score:
            best, score = pname, s
    if best is not None:
        return best, resolve(presets[best]["map"], bone_names)
    return "fuzzy", fuzzy_map(bone_names)


def report(preset_name, mapping, bone_names):
    """What the animator must know about a detected map: [(level, message)], level "WARNING" for
    anything unmapped or guessed, "INFO" otherwise."""
    out = []
    missing = [j for j in REQUIRED if j not in mapping]
    if missing:
        out.append(("WARNING", f"map these by hand: {', '.join(missing)}"))
    optional = [j for j in JOINT_NAMES if j not in REQUIRED and j not in mapping]
    if optional:
        out.append(("WARNING", f"not mapped (they will follow their parents): {', '.join(optional)}"))
    if preset_name == "fuzzy":
        out.append(("WARNING", "no preset matches this rig: the map is guessed from bone names; check it"))
    if not out:
        out.append(("INFO", f"bone map {preset_name}: all {len(JOINT_NAMES)} dance joints mapped"))
    return out


def check(mapping, bone_names):
    """Raise InputError naming the missing required bones (or mapped bones absent from the rig)."""
    names = set(bone_names)
    missing = [j for j in REQUIRED if not mapping.get(j)]
    if missing:
        raise InputError(f"the bone map lacks required dance joints: {', '.join(missing)}")
    absent = [f"{j} -> {b}" for j, b in mapping.items() if b and b not in names]
    if absent:
        raise InputError(f"the rig has no bone {absent[0]}" + (f" (and {len(absent) - 1} more)" if len(absent) > 1 else ""))
