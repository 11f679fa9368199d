"""Scene-level jobs shared by the operators and the `-c dance_synth` command: load a song or
MIDI into the scene (sequencer strip, frame range, melody curve), generate takes onto an armature.
Fallible work (decoding, generating) happens before the scene is touched, so an error leaves the
scene as it was.
"""
import json
import os
from dataclasses import dataclass

import bpy
import numpy as np

from . import bake, melody_curve
from .bake import scene_fps
from .core import audio, beats, melody, midi, seam, synth
from .core.errors import InputError


def _set_range(scene, seconds):
    scene.frame_end = scene.frame_start + max(1, int(round(seconds * scene_fps(scene)))) - 1


SONG_KEY = "dance_synth_song"


def song_strips(scene):
    """The sound strips Load Audio made (the user's own strips are never touched)."""
    se = scene.sequence_editor
    return [st for st in (se.strips if se else []) if st.get(SONG_KEY)]


def load_audio(context, path, add_strip=True, max_seconds=None):
    """Decode `path` (its first max_seconds when given), then: the song's sound strip at the start
    frame (replacing the strip of a song loaded before, so a render plays one song), frame range =
    song, melody curve keys."""
    scene = context.scene
    path = bpy.path.abspath(path)
    model = synth.load_model()
    y, sr = audio.load(path, max_seconds=max_seconds)            # raises AudioError
    for_line, for_beats = beats.song_onsets(y, sr)                # one spectrogram for both
    line = melody.rank_curve(melody.music_melody_line(y, sr, model.fps, onset=for_line))   # as synthesis reads music
    seconds = len(y) / sr
    if add_strip:
        se = scene.sequence_editor or scene.sequence_editor_create()
        for old in song_strips(scene):
            se.strips.remove(old)
        name = os.path.basename(path)
        strip = se.strips.new_sound(name, path, channel=1, frame_start=scene.frame_start)
        strip[SONG_KEY] = True
    b = beats.beat_track(y, sr, onset=for_beats)
    _set_range(scene, seconds)
    melody_curve.write_line(scene, line, line_fps=model.fps)
    set_beats(scene, b)
    scene.dance_synth.source = "AUDIO"
    return seconds


def load_midi(context, path):
    scene = context.scene
    path = bpy.path.abspath(path)
    model = synth.load_model()
    times, vel = midi.read_notes(path)                            # raises MidiError
    b = midi.read_beats(path)
    line = melody.rank_curve(melody.notes_melody_line(times, vel, model.fps))
    seconds = len(line) / model.fps
    _set_range(scene, seconds)
    melody_curve.write_line(scene, line, line_fps=model.fps)
    set_beats(scene, b)
    scene.dance_synth.source = "MIDI"
    return seconds


def set_beats(scene, b):
    """Keep the song's beats for generation and show them as timeline markers (downbeats named
    "bar N", other beats "beat"); the markers of an earlier song go, the user's own never."""
    s = scene.dance_synth
    fps = scene_fps(scene)
    try:
        ours = {(n, int(f)) for n, f in json.loads(s.beat_markers_json or "[]")}
    except (ValueError, TypeError):
        ours = set()
    for m in list(scene.timeline_markers):
        if (m.name, m.frame) in ours:
            scene.timeline_markers.remove(m)
    down = set(np.round(b.downbeats, 6).tolist())
    made, bar = [], 0
    for t in b.times:
        frame = scene.frame_start + int(round(t * fps))
        if round(float(t), 6) in down:
            bar += 1
            name = f"bar {bar}"
        else:
            name = "beat"
        scene.timeline_markers.new(name, frame=frame)
        made.append([name, frame])
    s.beat_markers_json = json.dumps(made)
    s.beats_json = json.dumps({"times": [float(t) for t in b.times], "tempo": b.tempo, "bar": b.bar,
                               "downbeats": [float(t) for t in b.downbeats], "steady": bool(b.steady),
                               "note": b.note})
    return b


def beats_for(scene, start_frame):
    """The core.beats.Beats (s, from start_frame) generation should sync to, or None: the loaded
    song's beats when steady, else (drawn curves with no song) a grid at the panel's tempo."""
    s = scene.dance_synth
    fps = scene_fps(scene)
    offset = (start_frame - scene.frame_start) / fps
    try:
        d = json.loads(s.beats_json) if s.beats_json else None
    except ValueError:
        d = None
    if d and d.get("steady"):
        try:
            b = beats.Beats(np.asarray(d["times"], np.float64), float(d["tempo"]), int(d.get("bar", 4)), True,
                            np.asarray(d.get("downbeats", []), np.float64))
        except (KeyError, TypeError, ValueError):
            return None
        if not 1 <= b.bar <= 32:          # a scene file from elsewhere: no trust in its bar
            b.bar, b.downbeats = 4, np.zeros(0)
        return b.shifted(offset)
    if d is None and s.source == "DRAWN":
        return beats.grid(s.preset_tempo, (scene.frame_end - start_frame + 1) / fps + 1.0)
    return None


def apply_preset(context, kind, tempo=120.0, seed=0):
    scene = context.scene
    model = synth.load_model()
    n = max(2, int(round((scene.frame_end - scene.frame_start + 1) / scene_fps(scene) * model.fps)))
    line = melody.preset_curve(kind, n, model.fps, tempo, seed)
    melody_curve.write_line(scene, line, line_fps=model.fps)
    scene.dance_synth.source = "DRAWN"      # no longer the song's line: it maps linearly


def scale_curve(context, scale, offset):
    fc = melody_curve.find_fcurve(context.scene)
    if fc is None or len(fc.keyframe_points) == 0:
        raise InputError("no melody curve to scale")
    k = melody_curve.read_keys(fc)
    k[:, 1] = k[:, 1] * scale + offset
    melody_curve.write_keys(fc, k)


@dataclass
class GenerateParams:
    style: str
    seed: int = 0
    takes: int = 1
    temperature: float = 1.0
    control_gain: float = None    # melody follow strength (core.control.ControlLoop); None = its CONTROL_GAIN
    seconds: float = 0.0          # 0: the scene's frame range
    foot_lock: bool = True
    keep_on_stage: bool = True    # False: free travel (core.stage)
    keep_moving: bool = True      # False: a still random take stays as sampled (core.synth.still_start)
    clean_start: bool = True      # False: a take whose start pops is not drawn again (core.synth.REDRAWS)
    use_melody: bool = True       # False: random dance
    beat_sync: float = 0.0        # 0..1: re-time onto the scene's beats (beats_for)
    melody_source: str = None     # "music" (audio/MIDI: mapped by rank), "curve" (drawn: linearly);
    #                               None: from the scene's Source setting (melody_source_of)
    start_frame: int = None
    take: int = None              # one take number (1-based) of the batch alone; None: takes 1..takes


def take_notes(actions):
    """What Generate reports of its takes besides their names, from each take's info (core.synth):
    'stood still, went on afresh: take at 16.8 s, ...' (fresh_from_s) and 'start drawn again:
    take (draw 2 of 2), ...' (seam_draws, kept_draw), or ''."""
    fresh, redrawn = [], []
    for a in actions:
        info = json.loads(a[bake.ACTION_KEY])
        if info.get("fresh_from_s"):
            fresh.append(f"{a.name} at " + ", ".join(f"{t:.1f} s" for t in info["fresh_from_s"]))
        draws = info.get("seam_draws", [])
        if len(draws) > 1:
            kept = info.get("kept_draw", 0)
            still = f", still {draws[kept]:.2f}x its p99" if draws[kept] > seam.SEAM_BOUND else ""
            redrawn.append(f"{a.name} (draw {kept + 1} of {len(draws)}{still})")
    return "; ".join(([f"stood still, went on afresh: {'; '.join(fresh)}"] if fresh else [])
                     + ([f"start popped, drawn again: {', '.join(redrawn)}"] if redrawn else []))


def settings_of(scene, p):
    """GenerateParams -> synth.Settings (how the takes are sampled)."""
    return synth.Settings.of(temperature=p.temperature, foot_lock=p.foot_lock, control_gain=p.control_gain,
                             melody_source=p.melody_source or melody_source_of(scene.dance_synth),
                             beat_sync=p.beat_sync, keep_on_stage=p.keep_on_stage, keep_moving=p.keep_moving,
                             clean_start=p.clean_start)


def melody_source_of(settings):
    """The scene's Source setting -> how synthesis maps its melody curve (synth.requested_line)."""
    return "music" if settings.source in ("AUDIO", "MIDI") else "curve"


def resolve_seconds(scene, p):
    if p.seconds and p.seconds > 0:
        return float(p.seconds)
    return (scene.frame_end - scene.frame_start + 1) / scene_fps(scene)


def generation_steps(context, p, armature=None, seed_motion=None):
    """Generator for modal operators: yields progress; returns (armature, actions).

    All model work runs before the scene is changed; the bake runs at the end in one go.
    """
    scene = context.scene
    model = synth.load_model()
    seconds = resolve_seconds(scene, p)
    start = scene.frame_start if p.start_frame is None else p.start_frame
    line = None
    if p.use_melody:
        n = int(round(seconds * model.fps))
        line = melody_curve.sample(scene, n, model.fps, start)    # raises MelodyError on an empty curve
    sync_beats = beats_for(scene, start) if p.beat_sync > 0 else None
    motions = yield from synth.generate_steps(p.style, seconds, p.seed, p.takes, take=p.take, melody=line,
                                              seed_motion=seed_motion, model=model, settings=settings_of(scene, p),
                                              beats=sync_beats)
    arm = armature if armature is not None and bake.skeleton_of(armature) is not None else None
    if arm is None:
        arm = bake.create_armature(context, model.skel, name="DanceRig")
    actions = [bake.bake_motion(context, arm, m, start_frame=start, assign=(k == 0)) for k, m in enumerate(motions)]
    return arm, actions


def generate(context, p, armature=None, seed_motion=None):
    it = generation_steps(context, p, armature, seed_motion)
    while True:
        try:
            next(it)
        except StopIteration as done:
            return done.value


def takes_of(arm_obj):
    """The add-on's actions for this armature, oldest first."""
    out = []
    for a in bpy.data.actions:
        raw = a.get(bake.ACTION_KEY)
        if raw:
            try:
                info = json.loads(raw)
            except ValueError:
                continue
            if arm_obj is not None and info.get("armature") == arm_obj.name:
                out.append(a)
    return out


def continue_take(context, arm_obj, p, extra_seconds):
    """Extend the active take from its last seed frames: a new action = old take + continuation."""
    from .core import retime
    model = synth.load_model()
    action = arm_obj.animation_data.action if arm_obj.animation_data else None
    if action is None or bake.ACTION_KEY not in action.keys():
        raise InputError("the armature has no dance take to continue")
    skel, rot, root, contacts, fps, start = bake.read_motion(arm_obj, action)
    rot_m, root_m, _ = retime.resample(rot, root, fps, model.fps)
    seed = synth.seed_from_motion(model, rot_m, root_m)
    total = extra_seconds + model.seed_frames / model.fps
    cont_start = start + int(round((len(rot) - 1) - (model.seed_frames - 1) / model.fps * fps))
    q = GenerateParams(**{**p.__dict__, "takes": 1, "take": None, "seconds": total, "start_frame": cont_start})
    line = None
    if p.use_melody:
        line = melody_curve.sample(context.scene, int(round(total * model.fps)), model.fps, cont_start)
    m = synth.generate(q.style, total, q.seed, 1, melody=line, seed_motion=seed, model=model,
                       settings=settings_of(context.scene, q))[0]
    # the continuation where the seed frames were: heading and position of the old take
    old_c = retime.resample(rot, root, fps, model.fps, contacts)[2]
    m.local_rot, m.root_pos, m.contacts = seam.splice(rot_m, root_m, old_c, m.local_rot, m.root_pos, m.contacts,
                                                      model.seed_frames)
    m.info["continued_from"] = action.name
    new = bake.bake_motion(context, arm_obj, m, start_frame=start)
    n_frames = json.loads(new[bake.ACTION_KEY])["frames"]
    context.scene.frame_end = max(context.scene.frame_end, start + n_frames - 1)
    return new
