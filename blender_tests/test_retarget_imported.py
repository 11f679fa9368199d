"""Retarget onto characters as Blender's importers deliver them, with Detect + Retarget defaults:
Mixamo through FBX (rotated 90 degrees, 0.01 scale) and glTF, glTF under a rotated empty, a
LAFAN-style rig whose rest pose faces +X, an older Rigify saved in IK mode. The issue's bars:
body tilt within 15 degrees of the dancer's, limbs within 12 degrees (mean), feet never below 3 %
of height and on the floor during contacts, no deform bone stretched by 1 %."""
import tempfile

import bpy
import pytest

import rig_checks
import rigs

KINDS = rigs.IMPORTED


@pytest.fixture(scope="module")
def dance():
    import dance_synth_addon
    from dance_synth_addon import dance_scene
    bpy.ops.wm.read_factory_settings(use_empty=True)
    dance_synth_addon.register()
    arm, acts = dance_scene.generate(bpy.context, dance_scene.GenerateParams(style="salsa", seconds=6.0, seed=2,
                                                                           use_melody=False))
    yield arm, acts[0]
    dance_synth_addon.unregister()


@pytest.mark.parametrize("kind", KINDS)
def test_detect_and_retarget_with_defaults(dance, kind):
    arm, take = dance
    rig = rigs.imported_character(kind, tempfile.mkdtemp())
    s = bpy.context.scene.dance_synth
    s.armature, s.take = arm, take.name
    s.target_rig = rig
    s.bone_map.clear()
    assert bpy.ops.dance_synth.bone_map_detect() == {"FINISHED"}
    assert bpy.ops.dance_synth.retarget() == {"FINISHED"}
    act = rig.animation_data.action
    m = rig_checks.measure(bpy.context.scene, arm, rig, act)
    dancer = rig_checks.dancer_feet(bpy.context.scene, arm, take)
    print(f"\n{kind}: object rot {tuple(round(v, 2) for v in rig.matrix_world.to_euler())}, "
          f"scale {rig.matrix_world.to_scale()[0]:.3f}; map {s.bone_map_preset}; " +
          ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in m.items()) +
          f"; the dancer's own contact height {dancer['contact_height']:.3f}")
    if kind.startswith("mixamo"):
        assert abs(rig.matrix_world.to_scale()[0] - 0.01) < 1e-5     # the importer's transform is kept
    if kind == "lafan_facing_x_fbx":
        assert s.bone_map_preset == "lafan" and abs(m["facing"] - 90.0) < 5.0
    if kind == "old_rigify_ik":
        assert s.bone_map_preset == "rigify"
        assert any("IK mode" in msg for _, msg in __import__("json").loads(s.retarget_report))
    assert m["tilt_mean"] < 15.0
    assert m["limb_mean"] < 12.0
    assert m["lowest"] > -0.03
    assert m["contact_height"] < 0.03 + max(0.0, dancer["contact_height"])
    assert m["stretch"] < 0.01


def test_unnamed_joints_take_a_hand_made_map_saved_and_loaded(dance, tmp_path):
    """glTF rigs can come with Node_N joint names: Detect can only guess (and says so), a map made
    by hand, saved and loaded as JSON, retargets as well as a preset does."""
    import json
    arm, take = dance
    rig = rigs.round_trip(bpy.context, rigs.mixamo_as_fbx_imports(bpy.context, "Unnamed"), "glb", str(tmp_path))
    real = {}
    for k, b in enumerate(list(rig.data.bones)):
        real[b.name.replace("mixamorig:", "")] = f"Node_{k}"
        b.name = f"Node_{k}"
    s = bpy.context.scene.dance_synth
    s.armature, s.target_rig = arm, rig
    s.bone_map.clear()
    assert bpy.ops.dance_synth.bone_map_detect() == {"FINISHED"}
    assert any(lv == "WARNING" for lv, _ in json.loads(s.retarget_report))
    from dance_synth_addon.core.skeleton import JOINT_NAMES
    names = {"Chest": "Spine2", "LeftToe": "LeftToeBase", "RightToe": "RightToeBase"}
    for it in s.bone_map:
        it.target = real[names.get(it.source, it.source)]
    path = str(tmp_path / "unnamed_map.json")
    assert bpy.ops.dance_synth.bone_map_save(filepath=path) == {"FINISHED"}
    s.bone_map.clear()
    assert bpy.ops.dance_synth.bone_map_load(filepath=path) == {"FINISHED"}
    assert len([it for it in s.bone_map if it.target]) == len(JOINT_NAMES)
    assert bpy.ops.dance_synth.retarget() == {"FINISHED"}
    m = rig_checks.measure(bpy.context.scene, arm, rig, rig.animation_data.action)
    assert m["limb_mean"] < 12.0 and m["tilt_mean"] < 15.0 and m["lowest"] > -0.03 and m["stretch"] < 0.01


def test_headless_job_opens_a_blend_and_retargets_onto_its_character(dance, tmp_path):
    """`--blend file --rig NAME`: the saved character dances and is rendered (PNG frames). Last in
    the module: opening the file replaces the scene the other tests share."""
    import os
    from dance_synth_addon import cli
    rig = rigs.imported_character("mixamo_fbx", str(tmp_path))
    name = rig.name
    saved = str(tmp_path / "character.blend")
    bpy.ops.wm.save_as_mainfile(filepath=saved)
    before = os.path.getmtime(saved)
    frames = str(tmp_path / "frames") + "/"
    log = []
    code = cli.run(["generate", "--blend", saved, "--rig", name, "--style", "rumba", "--seconds", "1.2",
                    "--render", frames, "--resolution", "160x90", "--save", str(tmp_path / "out.blend")], log=log.append)
    assert code == 0, log
    assert any(m.startswith("retargeted onto " + name) for m in log)
    pngs = sorted(os.listdir(frames))
    assert len(pngs) == bpy.context.scene.frame_end - bpy.context.scene.frame_start + 1 and pngs[0].endswith(".png")
    assert os.path.getmtime(saved) == before                       # the input file is untouched
    assert cli.run(["generate", "--blend", saved, "--rig", name, "--style", "rumba", "--seconds", "1.2",
                    "--save", saved], log=log.append) == 2         # and may not be the output
