"""The melody line as an F-curve the animator edits in the Graph Editor: the scene custom
property `dance_melody`, keyed in bulk. The generator samples the curve as the user left it."""
import bpy
import numpy as np
from bpy_extras.anim_utils import action_ensure_channelbag_for_slot

from . import bake
from .core.errors import MelodyError

PROP = "dance_melody"
DATA_PATH = f'["{PROP}"]'


def _ensure_prop(scene):
    if PROP not in scene.keys():
        scene[PROP] = 0.0
        scene.id_properties_ui(PROP).update(min=-10.0, max=10.0, soft_min=0.0, soft_max=1.0,
                                            description="Dance melody line (relative): drives how much the dancer moves")


def find_fcurve(scene):
    """The melody F-curve, or None."""
    ad = scene.animation_data
    if ad is None or ad.action is None or ad.action_slot is None:
        return None
    from bpy_extras.anim_utils import action_get_channelbag_for_slot
    cb = action_get_channelbag_for_slot(ad.action, ad.action_slot)
    return cb.fcurves.find(DATA_PATH) if cb is not None else None


def ensure_fcurve(scene):
    """The melody F-curve, created on the scene's own action (a new 'DanceMelody' action if the
    scene has none; the scene's existing action otherwise, other curves untouched)."""
    fc = find_fcurve(scene)
    if fc is not None:
        return fc
    _ensure_prop(scene)
    ad = scene.animation_data or scene.animation_data_create()
    if ad.action is None:
        ad.action = bpy.data.actions.new("DanceMelody")
    if ad.action_slot is None:
        slot = ad.action.slots.new(id_type="SCENE", name=scene.name)
        ad.action_slot = slot
    cb = action_ensure_channelbag_for_slot(ad.action, ad.action_slot)
    fc = cb.fcurves.new(DATA_PATH, index=0, group_name="Dance Synth")
    return fc


def read_keys(fc):
    n = len(fc.keyframe_points)
    co = np.empty(2 * n, dtype=np.float32)
    if n:
        fc.keyframe_points.foreach_get("co", co)
    return co.reshape(-1, 2).astype(np.float64)


def write_keys(fc, keys):
    """Replace all keys of fc by keys (N, 2) (frame, value), in bulk, LINEAR."""
    from .bake import linear_enum
    keys = np.asarray(keys, dtype=np.float64).reshape(-1, 2)
    fc.keyframe_points.clear()
    n = len(keys)
    if n:
        fc.keyframe_points.add(n)
        fc.keyframe_points.foreach_set("co", keys.astype(np.float32).ravel())
        fc.keyframe_points.foreach_set("interpolation", np.full(n, linear_enum(), dtype=np.int32))
    fc.update()


def write_line(scene, line, start_frame=None, line_fps=None):
    """Write a melody line (one value per model frame at line_fps) as one key per scene frame."""
    scene_fps = bake.scene_fps(scene)
    start = scene.frame_start if start_frame is None else start_frame
    line = np.asarray(line, dtype=np.float64)
    line_fps = line_fps or scene_fps
    duration = (len(line) - 1) / line_fps
    n = int(np.floor(duration * scene_fps + 1e-6)) + 1
    t = np.arange(n) / scene_fps
    values = np.interp(t * line_fps, np.arange(len(line)), line)
    fc = ensure_fcurve(scene)
    write_keys(fc, np.column_stack([start + np.arange(n), values]))
    return fc


def sample(scene, n_frames, fps, start_frame=None):
    """The curve at the model's frame times: n_frames values, frame = start + t * scene_fps."""
    fc = find_fcurve(scene)
    if fc is None or len(fc.keyframe_points) == 0:
        raise MelodyError("the melody curve has no keys: load audio or MIDI, apply a preset, or draw one")
    scene_fps = bake.scene_fps(scene)
    start = scene.frame_start if start_frame is None else start_frame
    frames = start + np.arange(n_frames) / fps * scene_fps
    vals = np.array([fc.evaluate(float(f)) for f in frames])
    if not np.all(np.isfinite(vals)):
        raise MelodyError("the melody curve has non-finite values")
    return vals


def value_range(scene):
    fc = find_fcurve(scene)
    if fc is None or len(fc.keyframe_points) == 0:
        return None
    k = read_keys(fc)
    return float(k[:, 1].min()), float(k[:, 1].max()), len(k)


def has_keys(scene):
    """True when the scene has a melody curve with at least one key."""
    fc = find_fcurve(scene)
    return fc is not None and len(fc.keyframe_points) > 0
