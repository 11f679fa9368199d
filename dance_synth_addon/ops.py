"""Operators: thin. Each reads its properties, calls dance_scene/core, and turns a
DanceSynthError into one error report with the scene unchanged."""
import os
import time

import bpy
from bpy.props import FloatProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from . import dance_scene, melody_curve
from .core.errors import DanceSynthError, InputError


def _settings(context):
    return context.scene.dance_synth


def _params(s, use_melody=None):
    return dance_scene.GenerateParams(style=s.style, seed=s.seed, takes=s.takes, take=s.only_take or None,
                                      temperature=s.temperature,
                                      control_gain=s.melody_follow, seconds=s.seconds, foot_lock=s.foot_lock,
                                      keep_on_stage=s.keep_on_stage, keep_moving=s.keep_moving,
                                      clean_start=s.clean_start,
                                      use_melody=(s.source != "NONE") if use_melody is None else use_melody,
                                      beat_sync=s.beat_sync if s.source != "NONE" else 0.0,
                                      melody_source=dance_scene.melody_source_of(s))


def _beat_line(s):
    import json
    d = json.loads(s.beats_json)
    return (f"{len(d['times'])} beats at {d['tempo']:.0f} BPM as timeline markers"
            + (f" ({d['note']})" if d.get("note") else ""))


class Guarded:
    """Operator mixin: execute() calls run(); a DanceSynthError becomes one error report and
    CANCELLED (run() does its fallible work before changing the scene). run() may return an info line."""

    def execute(self, context):
        try:
            msg = self.run(context)
        except DanceSynthError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        if msg:
            self.report({"INFO"}, msg)
        return {"FINISHED"}


class DANCE_SYNTH_OT_load_audio(Guarded, bpy.types.Operator, ImportHelper):
    """Load a song: adds it to the sequencer, sets the frame range, writes its melody line"""
    bl_idname = "dance_synth.load_audio"
    bl_label = "Load Audio"
    bl_options = {"REGISTER", "UNDO"}
    filter_glob: StringProperty(default="*.wav;*.mp3;*.ogg;*.flac", options={"HIDDEN"})

    def run(self, context):
        secs = dance_scene.load_audio(context, self.filepath)
        s = _settings(context)
        s.audio_path = self.filepath                       # load_audio set Source
        return f"Loaded {secs:.1f} s of audio; the melody line is on the scene's 'dance_melody' curve; " + _beat_line(s)


class DANCE_SYNTH_OT_load_midi(Guarded, bpy.types.Operator, ImportHelper):
    """Load a MIDI file: its note onsets become the melody line"""
    bl_idname = "dance_synth.load_midi"
    bl_label = "Load MIDI"
    bl_options = {"REGISTER", "UNDO"}
    filter_glob: StringProperty(default="*.mid;*.midi", options={"HIDDEN"})

    def run(self, context):
        secs = dance_scene.load_midi(context, self.filepath)
        s = _settings(context)
        s.midi_path = self.filepath
        return f"Loaded {secs:.1f} s of MIDI; " + _beat_line(s)


class DANCE_SYNTH_OT_melody_reset(Guarded, bpy.types.Operator):
    """Rewrite the melody curve from the loaded audio or MIDI file (drops your edits)"""
    bl_idname = "dance_synth.melody_reset"
    bl_label = "Reset from Source"
    bl_options = {"REGISTER", "UNDO"}

    def run(self, context):
        s = _settings(context)
        # the MIDI file when it is the source or the only file; else the audio file
        if s.midi_path and (s.source == "MIDI" or not s.audio_path):
            dance_scene.load_midi(context, s.midi_path)         # sets Source back (mapped by rank)
        elif s.audio_path:
            dance_scene.load_audio(context, s.audio_path, add_strip=not dance_scene.song_strips(context.scene))
        else:
            raise InputError("no audio or MIDI file loaded")


class DANCE_SYNTH_OT_melody_preset(Guarded, bpy.types.Operator):
    """Replace the melody curve by a preset shape over the scene's frame range"""
    bl_idname = "dance_synth.melody_preset"
    bl_label = "Apply Preset"
    bl_options = {"REGISTER", "UNDO"}

    def run(self, context):
        s = _settings(context)
        dance_scene.apply_preset(context, s.preset, s.preset_tempo, s.seed)    # sets Source to Drawn


class DANCE_SYNTH_OT_melody_scale(Guarded, bpy.types.Operator):
    """Scale and offset every key of the melody curve"""
    bl_idname = "dance_synth.melody_scale"
    bl_label = "Scale/Offset Curve"
    bl_options = {"REGISTER", "UNDO"}

    def run(self, context):
        s = _settings(context)
        dance_scene.scale_curve(context, s.melody_scale, s.melody_offset)


class DANCE_SYNTH_OT_melody_draw(bpy.types.Operator):
    """Draw the melody line: press, drag left to right, release (right-click/Esc cancels)"""
    bl_idname = "dance_synth.melody_draw"
    bl_label = "Draw Melody"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return context.area is not None and context.area.type == "GRAPH_EDITOR"

    def invoke(self, context, event):
        self.points = []
        self.drawing = False
        context.window_manager.modal_handler_add(self)
        context.workspace.status_text_set("Draw melody: press and drag left to right; right-click/Esc cancels")
        return {"RUNNING_MODAL"}

    def _add(self, context, event):
        v2d = context.region.view2d
        x, y = v2d.region_to_view(event.mouse_region_x, event.mouse_region_y)
        self.points.append((x, y))

    def modal(self, context, event):
        if event.type in {"RIGHTMOUSE", "ESC"}:
            context.workspace.status_text_set(None)
            return {"CANCELLED"}
        if event.type == "LEFTMOUSE" and event.value == "PRESS":
            self.drawing = True
            self._add(context, event)
        elif event.type == "MOUSEMOVE" and self.drawing:
            self._add(context, event)
        elif event.type == "LEFTMOUSE" and event.value == "RELEASE" and self.drawing:
            context.workspace.status_text_set(None)
            try:
                apply_stroke(context.scene, [p[0] for p in self.points], [p[1] for p in self.points])
            except DanceSynthError as e:
                self.report({"ERROR"}, str(e))
                return {"CANCELLED"}
            s = _settings(context)
            if s.source == "NONE":  # an edited song or MIDI line stays one (mapped by rank)
                s.source = "DRAWN"
            context.area.tag_redraw()
            return {"FINISHED"}
        return {"RUNNING_MODAL"}


def apply_stroke(scene, xs, ys):
    """Stroke (view coordinates) -> keys replacing that span of the melody curve."""
    from .core.stroke import merge_keys, stroke_to_keys
    new = stroke_to_keys(xs, ys)
    fc = melody_curve.ensure_fcurve(scene)
    melody_curve.write_keys(fc, merge_keys(melody_curve.read_keys(fc), new))


class DANCE_SYNTH_OT_generate(bpy.types.Operator):
    """Generate dance takes with TC-LSTM onto the dance armature (new actions; Esc cancels)"""
    bl_idname = "dance_synth.generate"
    bl_label = "Generate Dance"
    bl_options = {"REGISTER", "UNDO"}

    def _start(self, context):
        s = _settings(context)
        p = _params(s)
        self.note = None
        if p.use_melody and s.source in ("AUDIO", "MIDI") and not (s.audio_path or s.midi_path) \
                and not melody_curve.has_keys(context.scene):           # a first press with nothing loaded
            p.use_melody, p.beat_sync = False, 0.0
            self.note = "nothing loaded yet: a random dance (Load Audio or MIDI, or draw a melody line, to steer it)"
        self.job = dance_scene.generation_steps(context, p, s.armature)

    def _finish(self, context, result):
        arm, actions = result
        s = _settings(context)
        s.armature = arm
        s.take = actions[0].name
        notes = dance_scene.take_notes(actions)
        self.report({"INFO"}, f"Generated {len(actions)} take(s) on {arm.name}: {', '.join(a.name for a in actions)}"
                    + (f"; {self.note}" if getattr(self, "note", None) else "")
                    + (f"; {notes}" if notes else ""))

    def execute(self, context):  # synchronous (background mode, scripts)
        try:
            self._start(context)
            while True:
                next(self.job)
        except StopIteration as done:
            self._finish(context, done.value)
            return {"FINISHED"}
        except DanceSynthError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        try:
            self._start(context)
        except DanceSynthError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        wm = context.window_manager
        self.timer = wm.event_timer_add(0.01, window=context.window)
        wm.progress_begin(0, 100)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _end(self, context):
        """Timer, progress and status text away; safe to call twice."""
        wm = context.window_manager
        if getattr(self, "timer", None) is not None:
            wm.event_timer_remove(self.timer)
            self.timer = None
            wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)

    def modal(self, context, event):
        if event.type == "ESC":
            self.job.close()
            self._end(context)
            self.report({"WARNING"}, "Generation cancelled; nothing was changed")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        t0 = time.perf_counter()
        try:
            while time.perf_counter() - t0 < 0.1:  # keep the UI responsive
                frac = next(self.job)
                context.window_manager.progress_update(int(100 * frac))
                context.workspace.status_text_set(f"Dance Synth: generating {100 * frac:.0f}% (Esc cancels)")
        except StopIteration as done:
            self._end(context)
            self._finish(context, done.value)
            return {"FINISHED"}
        except DanceSynthError as e:
            self._end(context)
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        except BaseException:    # any other failure: the timer and progress go too, then it propagates
            self._end(context)
            self.job.close()
            raise
        return {"RUNNING_MODAL"}


class DANCE_SYNTH_OT_continue(Guarded, bpy.types.Operator):
    """Extend the active take from its last 30 frames (a longer dance, or a new melody for the rest)"""
    bl_idname = "dance_synth.continue_take"
    bl_label = "Continue Take"
    bl_options = {"REGISTER", "UNDO"}
    seconds: FloatProperty(name="Extend by (s)", default=0.0, min=0.0)

    def run(self, context):
        s = _settings(context)
        if s.armature is None:
            raise InputError("generate a dance first")
        act = dance_scene.continue_take(context, s.armature, _params(s), self.seconds or s.continue_seconds)
        s.take = act.name
        return f"New take {act.name}"


class DANCE_SYNTH_OT_bone_map_detect(bpy.types.Operator):
    """Fill the bone map from the target rig's bone names (preset, else fuzzy matching)"""
    bl_idname = "dance_synth.bone_map_detect"
    bl_label = "Detect Bone Map"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from . import retarget
        from .core import bonemap
        s = context.scene.dance_synth
        if s.target_rig is None or s.target_rig.type != "ARMATURE":
            self.report({"ERROR"}, "pick a target armature first")
            return {"CANCELLED"}
        names = [b.name for b in s.target_rig.data.bones]
        name, mapping = bonemap.detect(names)
        retarget.fill_settings(s, mapping, name)
        warn = retarget.set_report(s, bonemap.report(name, mapping, names))
        self.report({"WARNING"} if warn else {"INFO"}, f"Bone map: {name}" + (f"; {'; '.join(warn)}" if warn else ""))
        return {"FINISHED"}


class DANCE_SYNTH_OT_bone_map_save(Guarded, bpy.types.Operator, ExportHelper):
    """Save the bone map as a JSON file"""
    bl_idname = "dance_synth.bone_map_save"
    bl_label = "Save Bone Map"
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def run(self, context):
        from .core import bonemap
        s = context.scene.dance_synth
        bonemap.save_map_file(self.filepath, os.path.splitext(os.path.basename(self.filepath))[0],
                              {it.source: it.target for it in s.bone_map})


class DANCE_SYNTH_OT_bone_map_load(Guarded, bpy.types.Operator, ImportHelper):
    """Load a bone map JSON file (a preset or one you saved)"""
    bl_idname = "dance_synth.bone_map_load"
    bl_label = "Load Bone Map"
    bl_options = {"REGISTER", "UNDO"}
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def run(self, context):
        from . import retarget
        from .core import bonemap
        d = bonemap.load_map_file(self.filepath)
        s = context.scene.dance_synth
        retarget.fill_settings(s, d["map"], d["name"], s.target_rig)


class DANCE_SYNTH_OT_retarget(Guarded, bpy.types.Operator):
    """Retarget the active dance take onto the target rig as a new action"""
    bl_idname = "dance_synth.retarget"
    bl_label = "Retarget"
    bl_options = {"REGISTER", "UNDO"}

    def run(self, context):
        from . import retarget
        s = context.scene.dance_synth
        if s.target_rig is None:
            raise InputError("pick a target armature")
        lines = []
        act = retarget.retarget(context, s.armature, s.target_rig, retarget.mapping_from_settings(s, s.target_rig),
                                s.root_motion, s.foot_cleanup, report=lines)
        warn = retarget.set_report(s, lines)
        if warn:
            self.report({"WARNING"}, "; ".join(warn))
        return f"Retargeted onto {s.target_rig.name}: {act.name}"


classes = (DANCE_SYNTH_OT_load_audio, DANCE_SYNTH_OT_load_midi, DANCE_SYNTH_OT_melody_reset,
           DANCE_SYNTH_OT_melody_preset, DANCE_SYNTH_OT_melody_scale, DANCE_SYNTH_OT_melody_draw,
           DANCE_SYNTH_OT_generate, DANCE_SYNTH_OT_continue, DANCE_SYNTH_OT_bone_map_detect,
           DANCE_SYNTH_OT_bone_map_save, DANCE_SYNTH_OT_bone_map_load, DANCE_SYNTH_OT_retarget)
