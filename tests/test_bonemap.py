"""core/bonemap.py: presets load and validate; a preset's rig extras (Rigify's switches and the
controls' followed bones) apply only to rigs that have those bones."""
import json

import pytest

from dance_synth_addon.core import bonemap
from dance_synth_addon.core.errors import InputError


def test_rigify_preset_detected_with_its_extras():
    p = bonemap.load_presets()["rigify"]
    first = [v if isinstance(v, str) else v[0] for v in p["map"].values()]
    names = first + list(p["properties"]) + ["root", "hips", "MCH-thigh_parent.L"]
    names += [v for v in p["parents"].values()]
    preset, mapping = bonemap.detect(names)
    assert preset == "rigify" and mapping["LeftArm"] == "upper_arm_fk.L" and mapping["LeftToe"] == "toe_fk.L"
    props, parents = bonemap.rig_extras(names)
    assert props["upper_arm_parent.L"]["IK_FK"] == 1.0 and parents["thigh_fk.L"] == "torso"
    # a rig without those bones gets none of it
    assert bonemap.rig_extras(["Hips", "Spine", "LeftArm"]) == ({}, {})
    # older Rigify (2.9x): FK toes named toe.L / toe.R, and one switch bone missing: the rest stays
    old = [("toe.L" if n == "toe_fk.L" else "toe.R" if n == "toe_fk.R" else n) for n in names
           if n != "thigh_parent.R"]
    preset, mapping = bonemap.detect(old)
    assert preset == "rigify" and mapping["LeftToe"] == "toe.L" and mapping["RightToe"] == "toe.R"
    props, parents = bonemap.rig_extras(old)
    assert props["thigh_parent.L"]["IK_FK"] == 1.0 and "thigh_parent.R" not in props
    assert parents["toe.L"] == "foot_fk.L"


def test_lafan_style_names_pick_the_lafan_preset_and_cmu_its_own():
    body = ["Hips", "Neck", "Head"] + [s + n for s in ("Left", "Right")
                                       for n in ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot")]
    lafan = body + ["Spine", "Spine1", "Spine2", "Spine3", "Neck1", "LeftToeBase", "RightToeBase"]
    preset, mapping = bonemap.detect(lafan)
    assert preset == "lafan" and mapping["Chest"] == "Spine3" and mapping["LeftToe"] == "LeftToeBase"
    cmu = body + ["LowerBack", "Spine", "Spine1", "Neck1", "LeftToeBase", "RightToeBase"]
    assert bonemap.detect(cmu)[0] == "cmu_bvh"


def test_report_warns_on_anything_unmapped_or_guessed():
    lines = bonemap.report("fuzzy", {"Hips": "pelvis"}, ["pelvis"])
    assert all(lv == "WARNING" for lv, _ in lines) and any("by hand" in m for _, m in lines)
    full = {j: j for j in bonemap.JOINT_NAMES}
    assert bonemap.report("lafan", full, list(full)) == [("INFO", "bone map lafan: all 21 dance joints mapped")]


@pytest.mark.parametrize("bad", [{"properties": {"b": {"x": "on"}}}, {"properties": ["x"]}, {"parents": {"a": 3}}])
def test_bad_extras_are_refused(tmp_path, bad):
    d = {"name": "x", "map": {"Hips": "hips"}}
    d.update(bad)
    f = tmp_path / "m.json"
    f.write_text(json.dumps(d))
    with pytest.raises(InputError, match="properties|parents"):
        bonemap.load_map_file(str(f))


def test_target_rig_subset_keeps_ancestors_in_order():
    import numpy as np
    from dance_synth_addon.core.retarget import TargetRig
    names = ["root", "a", "b", "c", "d"]
    parents = np.array([-1, 0, 1, 0, 3])
    heads = np.arange(15.0).reshape(5, 3)
    rig = TargetRig(names, parents, heads, heads + 1, np.repeat(np.eye(3)[None], 5, 0))
    sub = rig.subset(["b"])
    assert sub.names == ["root", "a", "b"] and list(sub.parents) == [-1, 0, 1]
    assert np.array_equal(sub.heads[2], heads[2])
    sub = rig.subset(["d", "b"])
    assert sub.names == names and list(sub.parents) == list(parents)


def test_save_map_file_unwritable_path_is_a_clear_error(tmp_path):
    with pytest.raises(InputError, match="no_such_dir"):
        bonemap.save_map_file(str(tmp_path / "no_such_dir" / "m.json"), "m", {"Hips": "hips"})
