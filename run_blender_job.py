"""Run the add-on's headless job from the source tree, in the bpy module or a real Blender:

    python run_blender_job.py generate --audio song.wav --style waltz --render out/demo.mp4
    blender -b --python run_blender_job.py -- generate --audio song.wav --style waltz

(With the extension installed, `blender -b -c dance_synth generate ...` is the same job.)
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def main():
    import bpy
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    if not bpy.data.filepath:  # no .blend given: start from an empty scene, not the default cube
        bpy.ops.wm.read_factory_settings(use_empty=True)
    import dance_synth_addon
    dance_synth_addon.register()
    from dance_synth_addon import cli
    return cli.run(argv)


if __name__ == "__main__":
    sys.exit(main())
