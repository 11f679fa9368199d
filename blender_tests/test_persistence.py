"""Nothing the user made is lost: takes survive save and reopen (checked in a fresh process),
a second song replaces the first one's strip, a failing Generate leaves no timer behind."""
import json
import os
import subprocess
import sys

import bpy
import pytest

from conftest import EXAMPLE_WAV, ROOT

_REOPEN = """
import json, sys, bpy
bpy.ops.wm.open_mainfile(filepath=sys.argv[-2])
takes = sorted(a.name for a in bpy.data.actions if a.get("dance_synth"))
keys = {a.name: sum(len(fc.keyframe_points) for fc in a.layers[0].strips[0].channelbags[0].fcurves)
        for a in bpy.data.actions if a.get("dance_synth")}
json.dump({"takes": takes, "keys": keys}, open(sys.argv[-1], "w"))
"""


def reopen(path, tmp_path):
    """The takes (and their key counts) of a saved file, read by a new Python process."""
    out = str(tmp_path / "reopened.json")
    subprocess.run([sys.executable, "-c", _REOPEN, path, out], check=True, cwd=ROOT)
    with open(out) as f:
        return json.load(f)


def test_three_takes_and_two_generates_survive_save_and_reopen(addon, tmp_path):
    s = bpy.context.scene.dance_synth
    s.source, s.style, s.seconds, s.takes = "NONE", "waltz", 2.0, 3
    assert bpy.ops.dance_synth.generate() == {"FINISHED"}
    s.takes, s.seed = 1, 5
    assert bpy.ops.dance_synth.generate() == {"FINISHED"}      # orphaned the first batch before
    made = sorted(a.name for a in bpy.data.actions if a.get("dance_synth"))
    assert len(made) == 4
    path = str(tmp_path / "takes.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    got = reopen(path, tmp_path)
    assert got["takes"] == made and all(n > 0 for n in got["keys"].values())


def test_headless_job_saves_every_take(addon, tmp_path):
    from dance_synth_addon import cli
    path = str(tmp_path / "job.blend")
    assert cli.run(["generate", "--style", "salsa", "--seconds", "2", "--takes", "3", "--save", path]) == 0
    assert len(reopen(path, tmp_path)["takes"]) == 3


def test_headless_job_refuses_to_save_over_its_input(addon, tmp_path):
    from dance_synth_addon import cli
    before = open(EXAMPLE_WAV, "rb").read()
    assert cli.run(["generate", "--audio", EXAMPLE_WAV, "--style", "waltz", "--seconds", "2",
                    "--save", EXAMPLE_WAV], log=lambda m: None) == 2
    assert open(EXAMPLE_WAV, "rb").read() == before


def test_a_second_song_replaces_the_first_ones_strip(addon, tmp_path):
    from dance_synth_addon.core import audio
    import numpy as np
    other = str(tmp_path / "other.wav")
    audio.write_wav(other, np.sin(np.arange(22050 * 4) / 11.0) * 0.3, 22050)
    se = bpy.context.scene.sequence_editor_create()
    mine = se.strips.new_sound("my own track", other, channel=3, frame_start=1)   # the user's: kept
    assert bpy.ops.dance_synth.load_audio(filepath=EXAMPLE_WAV) == {"FINISHED"}
    assert bpy.ops.dance_synth.load_audio(filepath=other) == {"FINISHED"}
    ours = [st for st in se.strips if st.get("dance_synth_song")]
    assert len(ours) == 1 and ours[0].sound.filepath.endswith("other.wav")
    assert mine.name in se.strips


def test_modal_generate_cleans_up_on_any_exception(addon):
    """A failure that is not the project's own error still removes the timer and the progress."""
    from dance_synth_addon import ops

    class Ctx:
        class window_manager:
            removed = []
            ended = []

            @classmethod
            def event_timer_remove(cls, t):
                cls.removed.append(t)

            @classmethod
            def progress_end(cls):
                cls.ended.append(1)

            @staticmethod
            def progress_update(v):
                pass

        class workspace:
            @staticmethod
            def status_text_set(t):
                pass

    def broken():
        yield 0.1
        raise RuntimeError("a bug")

    class Op:      # the operator's own modal and _end, on a stand-in (bpy structs need registration)
        modal = ops.DANCE_SYNTH_OT_generate.modal
        _end = ops.DANCE_SYNTH_OT_generate._end

    op = Op()
    op.job, op.timer = broken(), "timer"
    ev = type("E", (), {"type": "TIMER"})()
    with pytest.raises(RuntimeError, match="a bug"):
        op.modal(Ctx, ev)
    assert Ctx.window_manager.removed == ["timer"] and Ctx.window_manager.ended == [1] and op.timer is None


def test_beats_become_markers_remade_on_reload_and_user_markers_stay(addon):
    from conftest import EXAMPLE_MID
    sc = bpy.context.scene
    mine = sc.timeline_markers.new("my cue", frame=7)
    same_name = sc.timeline_markers.new("beat", frame=3)          # a user marker that looks like ours
    assert bpy.ops.dance_synth.load_audio(filepath=EXAMPLE_WAV) == {"FINISHED"}
    d = json.loads(sc.dance_synth.beats_json)
    ours = [m for m in sc.timeline_markers if m.name in ("beat",) or m.name.startswith("bar ")]
    assert d["steady"] and abs(d["tempo"] - 112.35) < 0.5 and len(ours) == len(d["times"]) + 1
    assert any(m.name == "bar 1" for m in sc.timeline_markers)
    assert bpy.ops.dance_synth.load_midi(filepath=EXAMPLE_MID) == {"FINISHED"}
    d2 = json.loads(sc.dance_synth.beats_json)
    names = [(m.name, m.frame) for m in sc.timeline_markers]
    assert ("my cue", 7) in names and ("beat", 3) in names          # the user's markers stay
    assert len([n for n in names if n[0] == "beat" or n[0].startswith("bar ")]) == len(d2["times"]) + 1
    assert mine.name == "my cue" and same_name.frame == 3


def test_generate_with_beat_sync_on_a_loaded_song(addon):
    s = bpy.context.scene.dance_synth
    assert bpy.ops.dance_synth.load_audio(filepath=EXAMPLE_WAV) == {"FINISHED"}
    s.style, s.seconds, s.beat_sync = "waltz", 8.0, 1.0
    assert bpy.ops.dance_synth.generate() == {"FINISHED"}
    info = json.loads(s.armature.animation_data.action["dance_synth"])
    assert info.get("beat_anchors", 0) >= 2 and info.get("beat_pattern")


def test_first_generate_after_install_makes_a_random_dance(addon):
    """Default Source is Audio, nothing loaded: the first press still makes a dance."""
    s = bpy.context.scene.dance_synth
    assert s.source == "AUDIO"
    s.seconds = 2.0
    assert bpy.ops.dance_synth.generate() == {"FINISHED"}
    assert s.armature is not None and s.armature.animation_data.action is not None
