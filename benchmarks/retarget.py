"""Retarget speed: 60 s of dance at 30 fps onto Blender's human metarig (with and without foot
clean-up). Prints a table; asserts nothing. (Issue 6 asks for the generated Rigify rig, which the
retarget does not support yet: its DEF bones are constraint-driven; see the README.)

    python benchmarks/retarget.py
"""
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "blender_tests"))


def main():
    import bpy
    import dance_synth_addon
    from dance_synth_addon import dance_scene, retarget
    import rigs
    bpy.ops.wm.read_factory_settings(use_empty=True)
    dance_synth_addon.register()
    ctx = bpy.context
    ctx.scene.render.fps = 30
    arm, acts = dance_scene.generate(ctx, dance_scene.GenerateParams(style="salsa", seconds=60.0, use_melody=False))
    rig = rigs.build_metarig(ctx)
    rows = []
    for clean in (False, True):
        t0 = time.perf_counter()
        retarget.retarget(ctx, arm, rig, clean_feet=clean, action=acts[0])
        rows.append((clean, time.perf_counter() - t0))
    print(f"| retarget 60 s at 30 fps onto the human metarig ({len(rig.data.bones)} bones) | seconds |")
    print("|---|---|")
    for clean, dt in rows:
        print(f"| foot clean-up {'on' if clean else 'off'} | {dt:.3f} |")


if __name__ == "__main__":
    main()
