"""`blender -b -c dance_synth generate ...`: the headless job (register_cli_command).

Same verbs as `python -m dance_synth_addon.core`, plus --blend (the file to open first, e.g. one
holding the animator's character), --rig NAME (retarget onto that armature of the file), --render
out.mp4 or a folder/ for PNG frames (--engine, --resolution) and --save out.blend.
"""
import argparse
import json
import os
import sys

import bpy

from .core import bvh, synth
from .core.cli import (add_generate_args, beat_sync_of_args, check_outputs, melody_from_args, melody_source_of_args,
                       needed_seconds, out_paths)
from .core.errors import DanceSynthError

ENGINES = {"workbench": "BLENDER_WORKBENCH", "eevee": "BLENDER_EEVEE", "cycles": "CYCLES"}


def build_parser():
    ap = argparse.ArgumentParser(prog="blender -b -c dance_synth", description="dance_synth in Blender")
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate")
    add_generate_args(g)
    g.add_argument("--blend", help="open this .blend first (it is an input: never overwritten)")
    g.add_argument("--rig", help="retarget onto this armature object of the open .blend")
    g.add_argument("--root-motion", choices=("bone", "object"), default="bone")
    g.add_argument("--render", help="out.mp4 (video with the song), or a folder/ for PNG frames")
    g.add_argument("--engine", choices=sorted(ENGINES), default="workbench")
    g.add_argument("--resolution", default="1280x720")
    g.add_argument("--save", help="save the .blend here")
    g.add_argument("--out", help="also write the takes as BVH (take.bvh -> take_1.bvh ...)")
    sub.add_parser("styles")
    return ap


def run(argv, log=print):
    """The handler body; returns an exit code. Tests call this with argv."""
    args = build_parser().parse_args(argv)
    from . import dance_scene
    context = bpy.context
    if args.cmd == "styles":
        log("\n".join(synth.load_model().styles))
        return 0
    try:
        w, h = (int(v) for v in args.resolution.lower().split("x"))
    except ValueError:
        log(f"error: --resolution must look like 1280x720, got {args.resolution!r}")
        return 2
    try:
        if args.blend:
            path = os.path.abspath(args.blend)
            if not os.path.isfile(path):
                raise DanceSynthError(f"{args.blend}: no such .blend file")
            try:
                bpy.ops.wm.open_mainfile(filepath=path)
            except RuntimeError as e:
                raise DanceSynthError(f"{args.blend}: cannot open ({e})") from None
            context = bpy.context
        scene = context.scene
        video = bool(args.render) and args.render.lower().endswith((".mp4", ".mkv", ".mov"))
        bvh_paths = out_paths(args.out, args.takes, args.take)
        outs = [("--out", q) for q in bvh_paths] + [("--save", args.save)] + ([("--render", args.render)] if video else [])
        check_outputs(args, outs, (args.blend, bpy.data.filepath))
        if args.weights:
            synth.load_model(args.weights)
        use_melody = True
        if args.audio:
            dance_scene.load_audio(context, os.path.abspath(args.audio), max_seconds=needed_seconds(args))
        elif args.midi:
            dance_scene.load_midi(context, os.path.abspath(args.midi))
        elif args.melody:  # the same CSV reading as the core command line
            from . import melody_curve
            model = synth.load_model()
            line, length = melody_from_args(args, model.fps)
            melody_curve.write_line(scene, line, line_fps=model.fps)
            scene.frame_end = scene.frame_start + int(round(length * dance_scene.scene_fps(scene))) - 1
        else:
            use_melody = False
        if args.seconds:
            scene.frame_end = scene.frame_start + int(round(args.seconds * dance_scene.scene_fps(scene))) - 1
        elif not use_melody:
            scene.frame_end = scene.frame_start + int(round(20.0 * dance_scene.scene_fps(scene))) - 1
        p = dance_scene.GenerateParams(style=args.style, seed=args.seed, takes=args.takes, take=args.take,
                                       temperature=args.temperature, control_gain=args.melody_follow,
                                       seconds=args.seconds or 0.0,
                                       foot_lock=not args.no_foot_lock, keep_on_stage=not args.free_travel,
                                       keep_moving=not args.as_sampled, clean_start=not args.as_sampled,
                                       use_melody=use_melody,
                                       melody_source=melody_source_of_args(args), beat_sync=beat_sync_of_args(args))
        if args.melody and args.tempo:
            from .core import beats as beats_mod
            dance_scene.set_beats(scene, beats_mod.grid(args.tempo, (scene.frame_end - scene.frame_start + 1)
                                                        / dance_scene.scene_fps(scene) + 1.0))
        d = json.loads(scene.dance_synth.beats_json) if scene.dance_synth.beats_json else None
        if d and p.beat_sync > 0:
            if d.get("note"):
                log(f"note: {d['note']}")
            if not d.get("steady"):
                log("note: no steady beat found; the dance is not re-timed to it")
        rig = None
        if args.rig:  # checked before generating: a typo should not cost a generation
            rig = bpy.data.objects.get(args.rig)
            if rig is None or rig.type != "ARMATURE":
                arms = [o.name for o in bpy.data.objects if o.type == "ARMATURE"]
                raise DanceSynthError(f"no armature named {args.rig!r} in the file; armatures: {', '.join(arms) or 'none'}")
        arm, actions = dance_scene.generate(context, p)
        notes = dance_scene.take_notes(actions)
        log(f"generated {len(actions)} take(s) on {arm.name}: {', '.join(a.name for a in actions)}"
            + (f"; {notes}" if notes else ""))
        if rig is not None:
            from . import retarget
            lines = []
            act = retarget.retarget(context, arm, rig, root_motion=args.root_motion.upper(), report=lines)
            for level, msg in lines:
                log(f"{level.lower()}: {msg}")
            log(f"retargeted onto {rig.name}: action {act.name}")
        if args.out:
            from . import bake
            for a, path in zip(actions, bvh_paths):
                skel, rot, root, _, fps, _ = bake.read_motion(arm, a)
                bvh.write(path, skel, rot, root, fps)
                log(f"wrote {path}")
        if args.render:
            from . import render
            subject, bone = arm, None
            if rig is not None:       # the character dances: the dance armature and its body stay out of the frame
                subject, bone = rig, json.loads(act[retarget.RESULT_KEY])["map"]["Hips"]
                for o in [arm] + list(arm.children):
                    o.hide_render = True
            render.setup_stage(context, subject, (w, h), ENGINES[args.engine], follow_bone=bone)
            target = os.path.abspath(args.render)
            if not video and args.render.endswith(("/", os.sep)):
                target += os.sep            # a folder of frames (abspath drops the slash)
            os.makedirs(os.path.dirname(target) or ".", exist_ok=True)
            render.render(context, target, video=video)
            log(f"rendered {args.render}")
        if args.save:
            os.makedirs(os.path.dirname(os.path.abspath(args.save)) or ".", exist_ok=True)
            bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(args.save))
            log(f"saved {args.save}")
        return 0
    except DanceSynthError as e:
        log(f"error: {e}")
        return 2


def handler(argv):
    return run(list(argv))


def main_script():
    """`blender -b --python dance_synth_addon/cli.py -- generate ...` (a Blender without -c)."""
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    sys.exit(run(argv))
