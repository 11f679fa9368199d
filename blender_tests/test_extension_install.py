"""Build the extension zip, install it the way a user does, and run Generate from the installed copy."""
import os
import sys

import bpy
import pytest

from conftest import ROOT


def test_install_built_zip_and_generate():
    sys.path.insert(0, ROOT)
    import build_addon
    import addon_utils
    if "BLENDER_USER_RESOURCES" not in os.environ:
        pytest.skip("run through blender_tests/run.py (it sets a private BLENDER_USER_RESOURCES)")
    zip_path = build_addon.build()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    res = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    assert res == {"FINISHED"}
    try:
        mod_name = "bl_ext.user_default.dance_synth"
        assert mod_name in {m.__name__ for m in addon_utils.modules()} or mod_name in sys.modules
        op_cls = bpy.types.DANCE_SYNTH_OT_generate
        assert op_cls.__module__.startswith(mod_name), op_cls.__module__
        s = bpy.context.scene.dance_synth
        s.source, s.style, s.seconds = "NONE", "salsa", 2.0
        assert bpy.ops.dance_synth.generate() == {"FINISHED"}
        arm = s.armature
        assert arm is not None and arm.animation_data.action is not None
        # the installed copy's weights are the bundled ones
        from importlib import import_module
        core_synth = import_module(mod_name + ".core.synth")
        assert core_synth.load_model().path.startswith(os.environ["BLENDER_USER_RESOURCES"])
    finally:
        addon_utils.disable("bl_ext.user_default.dance_synth", default_set=True)
