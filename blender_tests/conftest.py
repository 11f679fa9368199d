"""Fixtures: a fresh empty scene with the add-on registered from the source tree."""
import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
EXAMPLE_WAV = os.path.join(ROOT, "examples", "example_song.wav")
EXAMPLE_MID = os.path.join(ROOT, "examples", "example_song.mid")


@pytest.fixture
def addon():
    import bpy
    import dance_synth_addon
    bpy.ops.wm.read_factory_settings(use_empty=True)
    dance_synth_addon.register()
    yield dance_synth_addon
    dance_synth_addon.unregister()


def scene_state():
    """What an error must leave unchanged."""
    import bpy
    sc = bpy.context.scene
    fc_keys = None
    from dance_synth_addon import melody_curve
    fc = melody_curve.find_fcurve(sc)
    if fc is not None:
        fc_keys = tuple(tuple(k.co) for k in fc.keyframe_points)
    return (len(bpy.data.objects), len(bpy.data.actions), len(bpy.data.armatures), sc.frame_start, sc.frame_end,
            len(sc.sequence_editor.strips) if sc.sequence_editor else 0, fc_keys)
