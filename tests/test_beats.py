"""core/beats.py against librosa (the reference), MIDI beats from the tempo map, tempo folding,
songs with no steady beat, and the beat-sync warp (core/beatsync.py)."""
import os
import struct

import numpy as np
import pytest

from conftest import ROOT
from dance_synth_addon.core import audio, beats, beatsync, melody, midi, quat, retime, synth
from dance_synth_addon.core.errors import MelodyError

librosa = pytest.importorskip("librosa", reason="librosa is the reference beat tracker")
EXAMPLE = os.path.join(ROOT, "examples", "example_song.wav")


def f_measure(ref, est, tol=0.07):
    """Beat F-measure with a +-tol window, each estimate matching at most one reference (mir_eval's rule)."""
    ref, est = np.asarray(ref), np.asarray(est)
    if len(ref) == 0 or len(est) == 0:
        return 0.0
    used = np.zeros(len(est), bool)
    hits = 0
    for r in ref:
        d = np.where(used, np.inf, np.abs(est - r))
        j = int(np.argmin(d))
        if d[j] <= tol:
            used[j] = True
            hits += 1
    if hits == 0:
        return 0.0
    p, rc = hits / len(est), hits / len(ref)
    return 2 * p * rc / (p + rc)


def clicks(bpm, seconds, sr=22050, first=0.5):
    y = np.random.default_rng(0).normal(0, 0.002, int(seconds * sr)).astype(np.float32)
    for t in np.arange(first, seconds - 0.1, 60.0 / bpm):
        i = int(t * sr)
        y[i:i + 200] += np.hanning(200).astype(np.float32) * np.sin(np.arange(200) * 0.9).astype(np.float32)
    return y, sr


def test_median_onset_strength_matches_librosa():
    y, sr = audio.load(EXAMPLE)
    ours, _ = melody.onset_strength(y, sr, aggregate="median")
    ref = librosa.onset.onset_strength(y=y, sr=sr, aggregate=np.median)
    assert np.abs(ours - ref).max() < 1e-3 * ref.max()


@pytest.mark.parametrize("source", ["example song", "clicks 96 BPM", "clicks 140 BPM"])
def test_beats_match_librosa(source):
    if source == "example song":
        y, sr = audio.load(EXAMPLE)
    else:
        y, sr = clicks(float(source.split()[1]), 30.0)
    ours = beats.beat_track(y, sr)
    tempo, ref = librosa.beat.beat_track(y=y, sr=sr, units="time")
    tempo = float(np.atleast_1d(tempo)[0])
    f = f_measure(ref, ours.times)
    print(f"{source}: tempo {ours.tempo:.2f} vs librosa {tempo:.2f} BPM, F(70 ms) = {f:.3f}")
    assert ours.steady and abs(ours.tempo - tempo) <= 0.02 * tempo and f >= 0.9


def test_mel_spectrogram_db_matches_librosa():
    y, sr = audio.load(EXAMPLE)
    y = y[: int(10 * sr)]
    ours = melody.mel_spectrogram_db(y, sr)
    ref = librosa.power_to_db(librosa.feature.melspectrogram(y=y, sr=sr), top_db=80.0)
    assert ours.shape == ref.shape and np.abs(ours - ref).max() < 0.05
    assert np.allclose(melody.mel_centres_hz(sr), librosa.mel_frequencies(130, fmax=sr / 2)[1:-1])


def oom_pah(bar, seconds=40.0, bpm=90.0, sr=22050, start_beat=1):
    """A bass note and kick on each downbeat, a chord on the other beats (a waltz's oom-pah-pah when
    bar=3); the song starts on beat `start_beat` of a bar, so the downbeat is not its first beat."""
    rng = np.random.default_rng(1)
    n = int(seconds * sr)
    y = rng.normal(0, 0.003, n)
    t = np.arange(int(0.3 * sr)) / sr
    bass = np.sin(2 * np.pi * 55 * t) * np.exp(-t * 8) + np.sin(2 * np.pi * (45 + 80 * np.exp(-t * 30)) * t) * np.exp(-t * 12)
    chord = sum(np.sin(2 * np.pi * f * t) for f in (330, 415, 494)) * np.exp(-t * 10) * 0.3
    down = []
    for k, b in enumerate(np.arange(0.4, seconds - 0.4, 60.0 / bpm)):
        sig = bass if (k + start_beat) % bar == 0 else chord
        i = int(b * sr)
        m = min(n - i, len(sig))
        y[i:i + m] += sig[:m]
        if (k + start_beat) % bar == 0:
            down.append(b)
    return y.astype(np.float32), sr, np.array(down)


@pytest.mark.parametrize("bar", [3, 4])
def test_meter_and_downbeats_of_a_steady_song(bar):
    y, sr, down = oom_pah(bar)
    b = beats.beat_track(y, sr)
    assert b.bar == bar and b.meter_margin > 0.1
    assert f_measure(down, b.downbeats) > 0.9
    assert b.shifted(1.0).meter_margin == b.meter_margin


@pytest.mark.parametrize("folder,bar", [("DANCE_W_20", 3), ("DANCE_W_29", 3), ("DANCE_R_2", 4), ("DANCE_C_4", 4)])
def test_meter_of_real_songs(folder, bar):
    """Tang's waltz songs are in 3/4, its rumba and cha-cha songs in 4/4 (their first 60 s here)."""
    path = os.path.join(ROOT, "..", "shared", "data", "tang2018", folder, "audio.mp3")
    if not os.path.exists(path):
        pytest.skip("the training data (../shared/data) is not here")
    y, sr = librosa.load(path, sr=22050, mono=True, duration=60.0)
    assert beats.beat_track(y, sr).bar == bar


def test_example_song_downbeats_on_its_bar_lines():
    """examples/make_example_song.py writes 4/4 at 112 BPM from t = 0 with a quiet intro (the first
    tracked beat is beat 9): the downbeats up to the break (bar 8) fall on beats 0 mod 4. After the
    break the tracker, like librosa's, follows the louder off-beat hi-hat flux (half a beat late)."""
    y, sr = audio.load(EXAMPLE)
    b = beats.beat_track(y, sr)
    pos = b.downbeats * 112.0 / 60.0
    pos = pos[pos < 32]
    assert b.bar == 4 and len(pos) >= 5
    assert np.all(np.abs(pos - np.round(pos)) < 0.1) and np.all(np.round(pos) % 4 == 0)


def test_meter_not_guessed_from_too_few_beats():
    y, sr, _ = oom_pah(3, seconds=10.0)
    b = beats.beat_track(y, sr)
    assert b.bar == 4 and np.allclose(b.downbeats, b.times[::4]) and b.meter_margin == 0.0


def test_tempo_outside_40_240_is_folded_and_said():
    y, sr = clicks(300.0, 20.0)
    b = beats.beat_track(y, sr)
    assert 40 <= b.tempo <= 240
    assert beats.fold_tempo(300.0) == (150.0, True) and beats.fold_tempo(30.0) == (60.0, True)
    assert beats.fold_tempo(120.0) == (120.0, False)
    with pytest.raises(MelodyError):
        beats.fold_tempo(0.0)
    g = beats.grid(480.0, 4.0)
    assert abs(g.tempo - 240.0) < 1e-9 and "folded" in g.note


@pytest.mark.parametrize("kind", ["silence", "noise"])
def test_no_steady_beat_still_gives_beats_and_says_so(kind):
    sr = 22050
    y = np.zeros(sr * 10, np.float32) if kind == "silence" else \
        np.random.default_rng(1).normal(0, 0.3, sr * 10).astype(np.float32)
    b = beats.beat_track(y, sr)
    assert not b.steady and "no steady beat" in b.note and len(b.times) >= 4


def _midi_3_4(bpm=100.0, bars=4, tpq=480):
    us = int(round(60e6 / bpm))
    body = b"\x00\xff\x51\x03" + us.to_bytes(3, "big") + b"\x00\xff\x58\x04\x03\x02\x18\x08"
    body += b"".join(b"\x00\x90\x3c\x40" + bytes([0x83, 0x60]) + b"\x80\x3c\x00" for _ in range(3 * bars))
    body += b"\x00\xff\x2f\x00"
    return b"MThd" + struct.pack(">IHHH", 6, 0, 1, tpq) + b"MTrk" + struct.pack(">I", len(body)) + body


def test_midi_beats_follow_tempo_map_and_time_signature():
    b = midi.parse_beats(_midi_3_4(), "waltz.mid")
    assert b.bar == 3 and abs(b.tempo - 100.0) < 1e-6
    assert np.allclose(np.diff(b.times), 0.6) and np.allclose(b.downbeats, b.times[::3])


def test_warp_is_monotone_bounded_and_lands_beats():
    rng = np.random.default_rng(2)
    motion = np.cumsum(rng.uniform(0.4, 0.6, 40))             # steps about every 0.5 s
    music = np.arange(0.3, 20.0, 0.5)
    tau, src = beatsync.warp_map(motion, music, 20.0)
    assert np.all(np.diff(tau) > 0) and np.all(np.diff(src) > 0)
    slope = np.diff(src) / np.diff(tau)
    assert slope.min() >= 1 / beatsync.MAX_STRETCH - 1e-9 and slope.max() <= beatsync.MAX_STRETCH + 1e-9
    t = np.linspace(0, 20, 2001)
    w = beatsync.pchip(tau, src, t)
    assert np.all(np.diff(w) >= -1e-12)                         # never runs backwards
    assert len(tau) - 2 >= 25                                   # most beats anchored
    near = beatsync.warp_map(motion, music, 20.0, reach=0.05)
    moved = np.abs(near[1] - near[0])[1:-1]
    assert 0 < len(moved) < len(tau) - 2 and moved.max() < 0.05  # a short reach: fewer anchors, none far


def test_step_patterns_follow_the_count_in_the_songs_meter():
    four = beats.grid(120.0, 12.0)                          # 0.5 s beats, downbeats at 0, 2, 4 .. s
    steps = np.arange(0.0, 12.0, 0.45)                     # a take stepping about once a beat
    t, name = beatsync.target_beats(four, steps, "chacha")
    assert name == "cha-cha 2-3-4-and-1"
    assert np.allclose(t[:6], [0.0, 0.5, 1.0, 1.5, 1.75, 2.0])      # 1 | 2 3 4 and | 1
    t, name = beatsync.target_beats(four, steps, "rumba")
    assert name.startswith("rumba") and not np.any(np.isclose(t[:, None], four.downbeats[None]).any(1))
    t, _ = beatsync.target_beats(four, steps, "salsa")
    assert not np.any(np.isclose(t[:, None], np.arange(1.5, 12, 2.0)[None]).any(1))   # no step on 4 and 8
    three = beats.grid(120.0, 12.0, bar=3)
    assert beatsync.target_beats(three, steps, "chacha")[1] == "every beat"      # not a cha-cha meter
    t, name = beatsync.target_beats(three, np.arange(0.0, 12.0, 1.4), "waltz")
    assert name == "one per bar" and np.allclose(t, three.downbeats)             # half time in 3/4: bar lines
    assert beatsync.target_beats(four.times, steps, "chacha")[1] == "every beat"  # no downbeats known


def test_beats_shifted_keep_the_bar():
    b = beats.grid(120.0, 10.0, bar=3).shifted(0.75)
    assert np.isclose(b.times[0], 0.25) and np.isclose(b.downbeats[0], 0.75)
    assert list(b.bar_positions()[:4]) == [2, 0, 1, 2]


def test_beat_synced_take_steps_on_the_beat(tiny_model):
    """On the tiny model, a random take (re-timed): BAS against the grid rises over the off-beat
    control, and the take keeps its length."""
    grid = beats.grid(110.0, 21.0).times
    off = grid + 0.5 * 60 / 110.0
    res = {}
    for s in (0.0, 1.0):
        m = synth.generate("waltz", 20.0, seed=3, model=tiny_model, beats=grid, beat_sync=s)[0]
        pos = __import__("dance_synth_addon.core.skeleton", fromlist=["fk"]).fk(m.skeleton, m.local_rot, m.root_pos)[0]
        mb = beatsync.motion_beats(pos, m.fps)

        def bas(mu):
            mu = mu[(mu > 2) & (mu < 19)]
            return float(np.mean(np.exp(-np.abs(mu[:, None] - mb[None]).min(1) ** 2 / (2 * 0.05 ** 2))))
        res[s] = (bas(grid), bas(off), m)
    assert res[1.0][0] - res[1.0][1] > res[0.0][0] - res[0.0][1]
    assert res[1.0][0] > res[0.0][0]
    assert res[1.0][2].frames == res[0.0][2].frames == 600


def test_beat_sync_setting_is_checked(tmp_path, tiny_weights_path, capsys):
    from dance_synth_addon.core import cli
    code = cli.main(["generate", "--style", "waltz", "--seconds", "2", "--weights", tiny_weights_path,
                     "--beat-sync", "2", "--tempo", "120", "--out", str(tmp_path / "t.bvh")])
    assert code == 2 and "beat-sync" in capsys.readouterr().err


def test_phase_channels_turn_once_per_beat_and_are_off_without_beats():
    from dance_synth_addon.core.beatsync import phase_channels
    fps = 30.0
    ph = phase_channels([1.0, 2.0, 2.5], 120, fps)        # beats at frames 30, 60, 75
    assert np.allclose(ph[[30, 60, 75]], [[0, 1]] * 3, atol=1e-6)
    assert np.allclose(ph[45], [0, -1], atol=1e-6)         # halfway between 1 s and 2 s
    assert np.allclose(ph[0], [0, 1], atol=1e-6)           # 1 s before the first beat: one interval back
    assert np.allclose(ph[90], [0, 1], atol=1e-6)          # 0.5 s after the last: the last interval on
    assert np.allclose(np.hypot(ph[:, 0], ph[:, 1]), 1.0)
    assert not phase_channels([1.0], 50, fps).any() and phase_channels([1.0], 50, fps).shape == (50, 2)


def test_melody_take_is_nudged_onto_the_steps_by_at_most_its_reach(tiny_model):
    """With a melody, Beat Sync only re-times the sampled take, each shown frame a pose of the same
    take at most NUDGE_REACH_S away: the user's line stays the requested one (melody r is measured
    against it)."""
    fps = tiny_model.fps
    grid = beats.grid(110.0, 12.0)
    line = np.sin(np.arange(int(10 * fps)) / fps) + 2.0
    # a continuation (no lead-in cut, so no start offset taken from a re-timed frame), feet and
    # stage left alone, one candidate (no pick, core.beatpick): the warp is all that differs
    kw = dict(model=tiny_model, melody=line, beats=grid, foot_lock=False, keep_on_stage=False,
              seed_motion=tiny_model.seed_clips("waltz")[0], beat_candidates=1)
    off, on = (synth.generate("waltz", 10.0, seed=1, beat_sync=s, **kw)[0] for s in (0.0, 1.0))
    assert on.info["beat_mode"] == "nudged" and on.info["beat_pattern"] and "beat_mode" not in off.info
    assert on.info["beat_anchors"] > 0 and np.array_equal(on.requested, off.requested)
    assert not np.allclose(on.root_pos, off.root_pos)
    # the off take's root path, densely: every frame of the nudged take lies on it within the reach
    r = int(np.ceil(beatsync.NUDGE_REACH_S * fps))
    fine = np.arange(0, off.frames - 1 + 1e-9, 0.01)
    path = retime.at_frames(off.local_rot, off.root_pos, fine)[1]
    tol = 0.6 * np.linalg.norm(np.diff(path, axis=0), axis=-1).max()    # over half a grid step at the fastest
    for t in range(0, on.frames, 7):
        near = np.abs(fine - t) <= r + 0.01
        assert np.min(np.linalg.norm(path[near] - on.root_pos[t], axis=-1)) < tol + 1e-9, t
    random = synth.generate("waltz", 10.0, seed=1, model=tiny_model, beats=grid, beat_sync=1.0)[0]
    assert random.info["beat_mode"] == "re-timed"
