"""core/bonemap.py: presets load and validate; a preset's rig extras (Rigify's switches and the
controls' followed bones) apply only to rigs that have those bones."""
import json

import pytest

from dance_synth_addon.core import bonemap
from dance_synth_addon.core.errors import InputError


def test_rigify_preset_detected_with_its_extras():
    p = bonemap.load_presets()["rigify"]
    names = list(p["map"].values()) + list(p["properties"]) + ["root", "hips", "MCH-thigh_parent.L"]
    names += [v for v in p["parents"].values()]
    preset, mapping = bonemap.detect(names)
    assert preset == "rigify" and mapping["LeftArm"] == "upper_arm_fk.L"
    props, parents = bonemap.rig_extras(names)
    assert props["upper_arm_parent.L"]["IK_FK"] == 1.0 and parents["thigh_fk.L"] == "torso"
    # a rig without those bones gets none of it
    assert bonemap.rig_extras(["Hips", "Spine", "LeftArm"]) == ({}, {})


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
