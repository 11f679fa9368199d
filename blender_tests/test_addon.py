"""The add-on inside Blender (bpy 5.0.1): registration, operators, bake vs FK, melody curve, CLI."""
import json
import os

import bpy
import numpy as np
import pytest

from conftest import EXAMPLE_MID, EXAMPLE_WAV, scene_state


def test_register_unregister_twice():
    import dance_synth_addon
    bpy.ops.wm.read_factory_settings(use_empty=True)
    for _ in range(2):
        dance_synth_addon.register()
        assert hasattr(bpy.types.Scene, "dance_synth")
        assert hasattr(bpy.types, "DANCE_SYNTH_OT_generate") and hasattr(bpy.types, "DANCE_SYNTH_PT_generate")
        dance_synth_addon.unregister()
        assert not hasattr(bpy.types.Scene, "dance_synth")
        assert not hasattr(bpy.types, "DANCE_SYNTH_PT_generate")


@pytest.mark.parametrize("fps", [24, 30, 60])
def test_baked_armature_matches_core_fk(addon, fps):
    """Evaluated world joint positions at sample frames equal core's FK of the Motion (< 1 mm)."""
    from dance_synth_addon import bake
    from dance_synth_addon.core import retime, skeleton as S, synth
    ctx = bpy.context
    ctx.scene.render.fps = fps
    ctx.scene.frame_start = 5
    m = synth.generate("salsa", 4.0, seed=4)[0]
    arm = bake.create_armature(ctx, m.skeleton)
    bake.bake_motion(ctx, arm, m)
    rot, root, _ = retime.resample(m.local_rot, m.root_pos, m.fps, fps)
    pos, _ = S.fk(m.skeleton, rot, root)
    worst = 0.0
    for f in (0, 1, len(rot) // 3, len(rot) - 1):
        ctx.scene.frame_set(5 + f)
        for j, n in enumerate(m.skeleton.names):
            h = np.array(arm.matrix_world @ arm.pose.bones[n].head)
            worst = max(worst, float(np.linalg.norm(h - bake.to_blender(pos[f, j]))))
    print(f"bake vs FK at {fps} fps: max {worst * 1000:.4f} mm")
    assert worst < 1e-3


def test_load_audio_writes_the_core_melody_line(addon):
    from dance_synth_addon import bake, melody_curve
    from dance_synth_addon.core import audio, melody, synth
    assert bpy.ops.dance_synth.load_audio(filepath=EXAMPLE_WAV) == {"FINISHED"}
    sc = bpy.context.scene
    strips = sc.sequence_editor.strips
    assert len(strips) == 1 and strips[0].type == "SOUND"
    fps = bake.scene_fps(sc)
    y, sr = audio.load(EXAMPLE_WAV)
    assert sc.frame_end - sc.frame_start + 1 == round(len(y) / sr * fps)
    model = synth.load_model()
    core_line = melody.rank_curve(melody.music_melody_line(y, sr, model.fps))
    curve = melody_curve.sample(sc, len(core_line), model.fps)
    print(f"melody curve vs core line: max |diff| {np.abs(curve - core_line).max():.2e}")
    # keyed per scene frame (24 fps) and read back at 30: the rank curve is steep where many frames are close
    assert np.abs(curve - core_line).max() < 0.03 * core_line.max()


def test_operators_on_a_fresh_scene(addon):
    s = bpy.context.scene.dance_synth
    assert bpy.ops.dance_synth.load_midi(filepath=EXAMPLE_MID) == {"FINISHED"}
    s.preset, s.preset_tempo = "PULSES", 112.0
    assert bpy.ops.dance_synth.melody_preset() == {"FINISHED"}
    s.melody_scale, s.melody_offset = 2.0, 0.1
    assert bpy.ops.dance_synth.melody_scale() == {"FINISHED"}
    assert s.source == "DRAWN"                  # a preset is no longer the song's line
    assert bpy.ops.dance_synth.melody_reset() == {"FINISHED"}
    assert s.source == "MIDI"
    s.style, s.seconds, s.takes = "rumba", 3.0, 2
    assert bpy.ops.dance_synth.generate() == {"FINISHED"}
    arm = s.armature
    assert arm is not None and arm.animation_data.action.name.startswith("rumba_s0_t1")
    from dance_synth_addon import dance_scene
    takes = dance_scene.takes_of(arm)
    assert len(takes) == 2
    s.take = takes[1].name
    assert arm.animation_data.action == takes[1]
    n_before = len(bpy.data.actions)
    s.continue_seconds = 2.0
    assert bpy.ops.dance_synth.continue_take() == {"FINISHED"}
    assert len(bpy.data.actions) == n_before + 1
    new = arm.animation_data.action
    info = json.loads(new["dance_synth"])
    assert info["continued_from"] == takes[1].name
    assert info["frames"] > json.loads(takes[1]["dance_synth"])["frames"]


def test_melody_source_decides_how_the_curve_maps_onto_the_style(addon):
    """Audio and MIDI lines are asked for by distribution, a drawn curve linearly (synth.requested_line)."""
    from dance_synth_addon import dance_scene, ops
    s = bpy.context.scene.dance_synth
    for src, want in (("AUDIO", "music"), ("MIDI", "music"), ("DRAWN", "curve")):
        s.source = src
        assert ops._params(s).melody_source == want
    # the scene jobs record what they wrote, for scripts that call them without the operators
    s.source = "NONE"
    dance_scene.load_midi(bpy.context, EXAMPLE_MID)
    assert dance_scene.melody_source_of(s) == "music" and s.source == "MIDI"
    dance_scene.apply_preset(bpy.context, "PULSES")
    assert dance_scene.melody_source_of(s) == "curve" and s.source == "DRAWN"


def test_generate_never_overwrites_actions(addon):
    s = bpy.context.scene.dance_synth
    s.source, s.style, s.seconds = "NONE", "waltz", 2.0
    bpy.ops.dance_synth.generate()
    first = s.armature.animation_data.action
    keys = [tuple(k.co) for k in first.layers[0].strips[0].channelbags[0].fcurves[0].keyframe_points]
    bpy.ops.dance_synth.generate()     # same seed, same armature: a new action beside the old one
    second = s.armature.animation_data.action
    assert second != first and first.name in bpy.data.actions
    assert [tuple(k.co) for k in first.layers[0].strips[0].channelbags[0].fcurves[0].keyframe_points] == keys


def test_edited_curve_changes_what_generate_makes(addon):
    from dance_synth_addon import bake, melody_curve
    from dance_synth_addon.ops import apply_stroke
    sc = bpy.context.scene
    s = sc.dance_synth
    s.source, s.style, s.seconds = "DRAWN", "modern", 4.0
    s.preset = "FLAT"
    bpy.ops.dance_synth.melody_preset()
    bpy.ops.dance_synth.generate()
    a = bake.read_motion(s.armature, s.armature.animation_data.action)[1]
    # draw a stroke over part of the span, as the modal operator would
    xs = np.linspace(20, 80, 40)
    apply_stroke(sc, xs, 0.5 + 0.5 * np.sin(xs / 6.0))
    fc = melody_curve.find_fcurve(sc)
    keys = melody_curve.read_keys(fc)
    assert np.all(np.diff(keys[:, 0]) > 0) and keys[:, 1].max() > 0.9
    bpy.ops.dance_synth.generate()
    b = bake.read_motion(s.armature, s.armature.animation_data.action)[1]
    assert a.shape == b.shape and not np.allclose(a, b)


@pytest.mark.parametrize("case", ["missing_file", "corrupt_audio", "no_curve_keys", "unknown_style", "bad_midi"])
def test_errors_report_and_leave_the_scene_unchanged(addon, tmp_path, case):
    s = bpy.context.scene.dance_synth
    before = scene_state()
    if case == "missing_file":
        with pytest.raises(RuntimeError, match="no such audio file"):
            bpy.ops.dance_synth.load_audio(filepath=str(tmp_path / "nope.wav"))
    elif case == "corrupt_audio":
        p = tmp_path / "broken.mp3"
        p.write_bytes(b"ID3" + os.urandom(3000))
        with pytest.raises(RuntimeError, match="broken.mp3"):
            bpy.ops.dance_synth.load_audio(filepath=str(p))
    elif case == "bad_midi":
        p = tmp_path / "broken.mid"
        p.write_bytes(b"MThd\x00\x00\x00\x06\x00\x00\x00\x01\x01\xe0MTrk\x00\x00\x00\x10\x00\x90")
        with pytest.raises(RuntimeError, match="broken.mid"):
            bpy.ops.dance_synth.load_midi(filepath=str(p))
    elif case == "no_curve_keys":
        s.source, s.seconds = "DRAWN", 2.0
        before = scene_state()
        with pytest.raises(RuntimeError, match="melody curve has no keys"):
            bpy.ops.dance_synth.generate()
    else:
        from dance_synth_addon import dance_scene
        from dance_synth_addon.core.errors import InputError
        with pytest.raises(InputError, match="valid styles"):
            dance_scene.generate(bpy.context, dance_scene.GenerateParams(style="disco", seconds=2.0, use_melody=False))
    assert scene_state() == before


def test_cli_handler_generates_and_saves(addon, tmp_path):
    from dance_synth_addon import cli
    out = tmp_path / "job.blend"
    rc = cli.handler(["generate", "--midi", EXAMPLE_MID, "--style", "chacha", "--seconds", "3", "--seed", "2",
                      "--takes", "2", "--save", str(out), "--out", str(tmp_path / "t.bvh")])
    assert rc == 0 and out.exists() and (tmp_path / "t_2.bvh").exists()
    # the BVH opens in Blender's own importer
    bpy.ops.import_anim.bvh(filepath=str(tmp_path / "t_1.bvh"), use_fps_scale=False, update_scene_duration=False)
    imported = bpy.context.active_object
    assert imported.type == "ARMATURE" and len(imported.data.bones) == 21
    assert cli.handler(["generate", "--style", "nope", "--seconds", "3"]) == 2


def test_cli_melody_csv_and_continue_extends_the_range(addon, tmp_path):
    from dance_synth_addon import cli, melody_curve
    p = tmp_path / "m.csv"
    p.write_text("time_seconds,value\n0,0\n1.5,1\n3,0\n")
    assert cli.handler(["generate", "--melody", str(p), "--style", "waltz", "--seed", "1"]) == 0
    sc = bpy.context.scene
    keys = melody_curve.read_keys(melody_curve.find_fcurve(sc))
    assert keys[:, 1].max() > 0.9 and sc.frame_end - sc.frame_start + 1 >= 70
    s = sc.dance_synth
    s.armature = bpy.data.objects["DanceRig"]
    s.source, s.style, s.continue_seconds = "NONE", "waltz", 2.0
    end = sc.frame_end
    assert bpy.ops.dance_synth.continue_take() == {"FINISHED"}
    assert sc.frame_end > end


def test_keep_moving_and_clean_start_reach_the_sampling(addon):
    """The panel's Keep Moving (shown for random dance) and Clean Start are the sampling's."""
    from dance_synth_addon import dance_scene, ops
    s = bpy.context.scene.dance_synth
    before = s.source, s.keep_moving, s.clean_start
    try:
        s.source = "NONE"
        for name in ("keep_moving", "clean_start"):
            for on in (False, True):
                setattr(s, name, on)
                p = ops._params(s)
                assert getattr(p, name) is on and getattr(dance_scene.settings_of(bpy.context.scene, p), name) is on
    finally:
        s.source, s.keep_moving, s.clean_start = before


def test_a_take_that_went_on_afresh_says_when(addon):
    """Generate's report names where a still random take went on afresh (from the take's info)."""
    from dance_synth_addon import bake, dance_scene
    from dance_synth_addon.core import synth
    model = synth.load_model()
    model.still_z["waltz"] = 0.0                       # any window slower than the mean is still
    m = synth.generate("waltz", 12.0, seed=0, model=model, clean_start=False)[0]
    times = m.info.get("fresh_from_s")
    assert times
    arm = bake.create_armature(bpy.context, m.skeleton, name="FreshTest", with_mesh=False)
    action = bake.bake_motion(bpy.context, arm, m)
    assert dance_scene.take_notes([action]) == ("stood still, went on afresh: "
                                                f"{action.name} at " + ", ".join(f"{t:.1f} s" for t in times))
    plain = bake.bake_motion(bpy.context, arm, synth.generate("waltz", 4.0, seed=0, keep_moving=False)[0])
    assert dance_scene.take_notes([plain]) == ""
    m.info.update(fresh_from_s=[], seam_draws=[1.9, 1.2], kept_draw=1)       # a start drawn again (core.synth)
    redrawn = bake.bake_motion(bpy.context, arm, m)
    assert dance_scene.take_notes([redrawn]) == f"start popped, drawn again: {redrawn.name} (draw 2 of 2)"
    m.info.update(seam_draws=[1.6, 1.9, 1.7, 1.8], kept_draw=0)
    assert dance_scene.take_notes([bake.bake_motion(bpy.context, arm, m)]).endswith("(draw 1 of 4, still 1.60x its p99)")
