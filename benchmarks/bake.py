"""Bake speed in Blender (bpy): 60 s of dance at 60 fps onto the dance armature, and the time
from pressing Generate to keys on screen for a 60 s song. Prints a table; asserts nothing.

    python benchmarks/bake.py
"""
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)


def main():
    import bpy
    import numpy as np
    import dance_synth_addon
    from dance_synth_addon import bake
    from dance_synth_addon.core import audio, synth
    bpy.ops.wm.read_factory_settings(use_empty=True)
    dance_synth_addon.register()
    ctx = bpy.context
    ctx.scene.render.fps = 60
    m = synth.generate("waltz", 60.0, seed=0)[0]
    arm = bake.create_armature(ctx, m.skeleton)
    t0 = time.perf_counter()
    act = bake.bake_motion(ctx, arm, m)
    bake_s = time.perf_counter() - t0
    n_keys = sum(len(fc.keyframe_points) for fc in act.layers[0].strips[0].channelbags[0].fcurves)
    # a 60 s song: the example song looped to 60 s, written as a WAV
    y, sr = audio.load(os.path.join(ROOT, "examples", "example_song.wav"))
    y = np.tile(y, int(np.ceil(60 * sr / len(y))))[: int(60 * sr)]
    import tempfile
    path = os.path.join(tempfile.mkdtemp(), "bench_song.wav")
    audio.write_wav(path, y, sr)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ctx.scene.render.fps = 30
    t0 = time.perf_counter()
    bpy.ops.dance_synth.load_audio(filepath=path)
    load_s = time.perf_counter() - t0
    s = ctx.scene.dance_synth
    s.style = "waltz"
    t0 = time.perf_counter()
    bpy.ops.dance_synth.generate()
    gen_s = time.perf_counter() - t0
    print("| what | seconds |")
    print("|---|---|")
    print(f"| bake 60 s at 60 fps ({n_keys} keys, bulk foreach_set) | {bake_s:.3f} |")
    print(f"| load a 60 s song (decode, onset strength, sequencer strip, melody curve) | {load_s:.3f} |")
    print(f"| Generate for the 60 s song at 30 fps (sample curve, TC-LSTM, foot lock, bake) | {gen_s:.3f} |")
    os.remove(path)


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from report import results
    with results("RESULTS_bake.md", "Bake speed", "python benchmarks/bake.py " + " ".join(sys.argv[1:])):
        main()
