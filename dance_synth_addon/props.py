"""The add-on's settings: one PropertyGroup on the scene (Scene.dance_synth)."""
import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty,
                       PointerProperty, StringProperty)

from .core.synth import CONTROL_GAIN

_style_items = []   # Blender needs the enum item list kept alive
_take_items = []


def style_items(self, context):
    global _style_items
    try:
        from .core import synth
        styles = synth.load_model().styles
    except Exception as e:  # noqa: BLE001 - a broken weights file must not break the panel
        _style_items = [("NONE", "No weights", str(e)[:200])]
        return _style_items
    _style_items = [(s, s.capitalize(), f"Dance type {s}") for s in styles]
    return _style_items


def take_items(self, context):
    global _take_items
    from . import dance_scene
    arm = self.armature
    acts = dance_scene.takes_of(arm) if arm else []
    _take_items = [(a.name, a.name, "Dance take") for a in acts] or [("NONE", "No takes", "")]
    return _take_items


def _take_update(self, context):
    from . import bake
    if self.armature and self.take in bpy.data.actions:
        bake.assign_action(self.armature, bpy.data.actions[self.take])


def _is_armature(self, obj):
    return obj.type == "ARMATURE"


class DanceBoneMapItem(bpy.types.PropertyGroup):
    source: StringProperty(name="Dance bone")
    target: StringProperty(name="Rig bone")


class DanceSynthSettings(bpy.types.PropertyGroup):
    source: EnumProperty(name="Source", items=[
        ("NONE", "None (random)", "Random dance: no melody control"),
        ("AUDIO", "Audio", "Music melody line from an audio file (wav/mp3/ogg/flac); its louder and quieter "
                           "moments map onto the style's speeds by rank"),
        ("MIDI", "MIDI", "Melody line from MIDI note onsets, mapped like audio"),
        ("DRAWN", "Drawn", "A melody line drawn or edited in the Graph Editor; its range maps linearly onto "
                           "the style's"),
    ], default="AUDIO")
    audio_path: StringProperty(name="Audio", subtype="FILE_PATH")
    midi_path: StringProperty(name="MIDI", subtype="FILE_PATH")
    style: EnumProperty(name="Style", items=style_items)
    seed: IntProperty(name="Seed", default=0, min=0)
    takes: IntProperty(name="Takes", default=1, min=1, max=16)
    only_take: IntProperty(name="Only Take", default=0, min=0, max=16,
                           description="0: generate takes 1..Takes; N: regenerate take N of this seed alone "
                                       "(the same dance as take N of a batch)")
    temperature: FloatProperty(name="Temperature", default=1.0, min=0.0, max=3.0,
                               description="Sampling temperature: 0 follows the mean, higher is wilder")
    melody_follow: FloatProperty(name="Melody Follow", default=CONTROL_GAIN, min=0.0, max=16.0,
                                 description="How hard the dance is pushed toward the melody line's level, through the "
                                             "control signal and the sampling spread (0: the paper's trend-only "
                                             "control, looser and closer to the data)")
    seconds: FloatProperty(name="Length (s)", default=0.0, min=0.0, max=1800.0,
                           description="0: the song's length / the scene's frame range")
    foot_lock: BoolProperty(name="Foot lock", default=True, description="Pin feet while in contact, as firmly as the weights say for the style (the bundled: waltz and rumba feet keep half their glide)")
    keep_on_stage: BoolProperty(name="Keep on Stage", default=True,
                                description="Keep the dancer within the floor area its style's dances use; "
                                            "off: let it travel")
    keep_moving: BoolProperty(name="Keep Moving", default=True,
                              description="A random take that stands still goes on as a fresh take from another "
                                          "seed clip, joined without a jump (the styles the weights are calibrated "
                                          "for: the bundled waltz, cha-cha, modern and tango); off: as sampled")
    clean_start: BoolProperty(name="Clean Start", default=True,
                              description="A take whose first 1.5 s move a joint faster than 1.5x its 99th "
                                          "percentile (a pop as it leaves its seed clip) is drawn again, up to 3 "
                                          "times, and the calmest start kept; off: as sampled")
    beat_sync: FloatProperty(name="Beat Sync", default=1.0, min=0.0, max=1.0,
                             description="Put the dance's steps on the music's beats. With a melody the take is "
                                         "sampled as 4 candidates, every 0.67 s the one on the beat and on its "
                                         "line kept (about 3x the sampling time), then nudged in time at most "
                                         "0.18 s; without one it is re-timed (0: off). "
                                         "Audio and MIDI use the song's beats; a drawn curve uses the song's beats "
                                         "if one is loaded, else the Tempo")
    beats_json: StringProperty(name="Beats", description="The loaded song's beats (JSON: times in s, tempo, "
                               "bar, steady); made by Load Audio / Load MIDI", options={"HIDDEN"})
    beat_markers_json: StringProperty(name="Beat markers", description="The timeline markers the add-on made "
                                      "(JSON [name, frame]): only these are removed on reload", options={"HIDDEN"})
    continue_seconds: FloatProperty(name="Extend by (s)", default=10.0, min=1.0, max=600.0)
    armature: PointerProperty(name="Dance armature", type=bpy.types.Object, poll=_is_armature)
    take: EnumProperty(name="Take", items=take_items, update=_take_update)
    preset: EnumProperty(name="Preset", items=[
        ("FLAT", "Flat", ""), ("RAMP_UP", "Ramp up", ""), ("RAMP_DOWN", "Ramp down", ""),
        ("PULSES", "Pulses", "One pulse per bar at the tempo"), ("RANDOM_WALK", "Random walk", "")])
    preset_tempo: FloatProperty(name="Tempo (BPM)", default=120.0, min=20.0, max=300.0)
    melody_scale: FloatProperty(name="Scale", default=1.0)
    melody_offset: FloatProperty(name="Offset", default=0.0)
    # retargeting
    target_rig: PointerProperty(name="Target rig", type=bpy.types.Object, poll=_is_armature)
    root_motion: EnumProperty(name="Root motion", items=[
        ("BONE", "On the hips bone", "Root translation keyed on the rig's hips/root bone"),
        ("OBJECT", "On the armature object", "Root translation keyed on the rig object")], default="BONE")
    foot_cleanup: BoolProperty(name="Clean feet", default=True, description="Plant the rig's feet during contacts: pinned, or gliding as the take's feet do where its style keeps part of their glide (waltz, rumba)")
    bone_map: CollectionProperty(type=DanceBoneMapItem)
    bone_map_index: IntProperty()
    bone_map_preset: StringProperty(name="Bone map preset")
    retarget_report: StringProperty(name="Retarget report", description="What the last Detect or Retarget "
                                    "found, as JSON [(level, message)]; the panel shows it")


classes = (DanceBoneMapItem, DanceSynthSettings)


def register():
    bpy.types.Scene.dance_synth = PointerProperty(type=DanceSynthSettings)


def unregister():
    del bpy.types.Scene.dance_synth
