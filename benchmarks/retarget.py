"""Retarget speed: 60 s of dance at 30 fps onto a Rigify rig generated from the human metarig (its
FK controls, see bonemaps/rigify.json) and onto the metarig itself, with and without foot
clean-up. Prints a table; asserts nothing.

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
    rows = []
    for label, build in (("generated Rigify rig", rigs.build_rigify), ("human metarig", rigs.build_metarig)):
        rig = build(ctx)
        for clean in (False, True):
            t0 = time.perf_counter()
            retarget.retarget(ctx, arm, rig, clean_feet=clean, action=acts[0])
            rows.append((f"{label} ({len(rig.data.bones)} bones)", clean, time.perf_counter() - t0))
    print("| retarget 60 s at 30 fps onto | foot clean-up | seconds |")
    print("|---|---|---|")
    for label, clean, dt in rows:
        print(f"| {label} | {'on' if clean else 'off'} | {dt:.3f} |")


if __name__ == "__main__":
    main()
