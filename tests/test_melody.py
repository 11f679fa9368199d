"""Melody lines: numpy onset strength vs librosa, dance melody line, control signal, scaling."""
import os

import numpy as np
import pytest

from conftest import ROOT
from dance_synth_addon.core import audio, melody, midi
from dance_synth_addon.core.errors import MelodyError

librosa = pytest.importorskip("librosa", reason="librosa is the reference for onset strength")


def compare(y, sr):
    ours, rate = melody.onset_strength(y, sr)
    ref = librosa.onset.onset_strength(y=y, sr=sr)
    assert rate == sr / 512
    assert ours.shape == ref.shape
    r = np.corrcoef(ours, ref)[0, 1]
    err = np.abs(ours - ref).max() / max(ref.max(), 1e-9)
    print(f"onset strength vs librosa at {sr} Hz: r = {r:.6f}, max error = {err:.2e} of the peak")
    return r, err


def test_onset_strength_matches_librosa_on_example_song():
    y, sr = audio.load(os.path.join(ROOT, "examples", "example_song.wav"))
    r, err = compare(y, sr)
    assert r > 0.99999 and err < 1e-4


def test_onset_strength_matches_librosa_on_synthetic_signals():
    rng = np.random.default_rng(0)
    sr = 44100
    t = np.arange(sr * 4) / sr
    y = (np.sin(2 * np.pi * 330 * t) * (np.sin(2 * np.pi * 1.7 * t) > 0.3)
         + 0.2 * rng.normal(size=t.size) * (t % 0.5 < 0.05)).astype(np.float32)
    r, err = compare(y, sr)
    assert r > 0.99999 and err < 1e-4
    r, err = compare(rng.normal(size=16000).astype(np.float32), 16000)
    assert r > 0.9999 and err < 1e-4


def test_onset_strength_chunking_does_not_change_the_result():
    rng = np.random.default_rng(1)
    y = rng.normal(size=22050 * 3).astype(np.float32)
    a, _ = melody.onset_strength(y, 22050, chunk_frames=2048)
    b, _ = melody.onset_strength(y, 22050, chunk_frames=17)
    assert np.allclose(a, b, atol=1e-5)


def test_silence_gives_a_flat_line_and_still_maps():
    y = np.zeros(22050 * 2, np.float32)
    line = melody.music_melody_line(y, 22050, 30.0)
    assert line.shape == (60,) and np.all(line == 0)
    out = melody.fit_to_style(line, {"mean": 3.0, "p05": 1.0, "p95": 5.0})
    assert np.all(out == 3.0)


def test_dance_melody_line_is_smoothed_sum_of_speeds():
    T, J = 90, 4
    pos = np.zeros((T, J, 3))
    pos[:, 0, 0] = np.arange(T) * 0.1      # 3 m/s at 30 fps
    pos[:, 2, 1] = np.arange(T) * 0.05     # 1.5 m/s
    line = melody.dance_melody_line(pos, 30.0, [0, 1, 2])
    assert np.allclose(line, 4.5)
    assert np.allclose(melody.dance_melody_line(pos, 30.0, [1, 3]), 0.0)


def test_control_signal_definition():
    fps = 30.0
    line = np.arange(100, dtype=float)          # L(t) = t
    c = melody.control_signal(line, fps)
    assert c.shape == (100, 12)
    assert np.allclose(c[0], np.arange(1, 13) * 2.5)   # L(t + k * 1/12 s) - L(t)
    assert np.allclose(c[-1], 0.0)                     # holds the last value past the end


def test_fit_to_style_maps_percentiles():
    x = np.linspace(-7, 3, 1001)
    out = melody.fit_to_style(x, {"mean": 3.0, "p05": 2.0, "p95": 6.0})
    assert np.isclose(np.percentile(out, 5), 2.0) and np.isclose(np.percentile(out, 95), 6.0)


QSTATS = {"mean": 3.0, "p05": 2.0, "p95": 6.0, "quantiles": list(np.linspace(1.0, 9.0, 21) ** 1.3)}


def test_match_to_style_gives_the_style_distribution_in_the_curve_order():
    rng = np.random.default_rng(0)
    x = np.exp(rng.normal(0, 1, 4001))                 # skewed, like an onset envelope
    out = melody.match_to_style(x, QSTATS)
    # the style's percentiles come out (against numpy's percentile as the reference) ...
    assert np.allclose(np.percentile(out, melody.QUANTILE_LEVELS), QSTATS["quantiles"], rtol=2e-3)
    # ... in the curve's order (louder stays faster; the ranks beyond 1..99 % hold the ends)
    by_x = out[np.argsort(x)]
    assert np.all(np.diff(by_x) >= 0) and np.all(np.diff(by_x[41:-41]) > 0)
    # a positive scale and offset of the curve changes nothing (the display normalises it)
    assert np.allclose(melody.match_to_style(3.0 * x + 2.0, QSTATS), out)


def test_match_to_style_ties_flat_curves_and_older_stats():
    q = np.asarray(QSTATS["quantiles"])
    assert np.array_equal(melody.rank_curve([0, 0, 0, 1, 2]), [0.25, 0.25, 0.25, 0.75, 1.0])
    assert np.all(melody.rank_curve(np.full(9, 2.0)) == 0.5)
    out = melody.match_to_style([0, 0, 0, 1, 2], QSTATS)          # the three zeros share ranks 0..2
    assert out[0] == out[1] == out[2] == np.interp(25.0, melody.QUANTILE_LEVELS, q)
    assert out[-1] == q[-1] and out[3] == np.interp(75.0, melody.QUANTILE_LEVELS, q)
    assert np.all(melody.match_to_style(np.full(50, 0.4), QSTATS) == 3.0)      # silence: the style's mean
    plain = {k: v for k, v in QSTATS.items() if k != "quantiles"}
    x = np.linspace(0, 1, 200)
    assert np.array_equal(melody.match_to_style(x, plain), melody.fit_to_style(x, plain))


@pytest.mark.parametrize("bad", [[], [np.nan, 1.0], [np.inf]])
def test_bad_curves_raise(bad):
    with pytest.raises(MelodyError):
        melody.fit_to_style(bad, {"mean": 3.0, "p05": 2.0, "p95": 6.0})
    with pytest.raises(MelodyError):
        melody.match_to_style(bad, QSTATS)


def test_midi_melody_line_peaks_at_notes(tmp_path):
    p = tmp_path / "n.mid"
    midi.write_notes(str(p), [(0.5, 0.1, 0, 60, 100), (1.5, 0.1, 0, 62, 50)], tempo_us=400000)
    t, v = midi.read_notes(str(p))
    assert np.allclose(t, [0.5, 1.5], atol=1e-3) and v == [100, 50]
    line = melody.notes_melody_line(t, v, 30.0)
    assert abs(np.argmax(line) - 15) <= 1 and line[45] < line[15]


def test_presets_and_csv(tmp_path):
    for k in melody.PRESETS:
        c = melody.preset_curve(k, 300, 30.0, 120.0, seed=1)
        assert c.shape == (300,) and np.all(np.isfinite(c))
    pulses = melody.preset_curve("PULSES", 300, 30.0, 120.0)
    assert pulses.max() > 0.9 and pulses.min() < 0.1
    p = tmp_path / "m.csv"
    p.write_text("time_seconds,value\n0,0\n1,1\n2,0\n")
    t, v = melody.read_melody_csv(str(p))
    assert list(t) == [0, 1, 2] and list(v) == [0, 1, 0]
    p.write_text("time_seconds,value\n0,0\n1,abc\n")
    with pytest.raises(MelodyError, match="line 3"):
        melody.read_melody_csv(str(p))


def test_mirror_to_cuts_or_plays_the_line_back_and_forth():
    np.testing.assert_array_equal(melody.mirror_to([1.0, 2.0, 3.0], 2), [1.0, 2.0])
    np.testing.assert_array_equal(melody.mirror_to([1.0, 2.0, 3.0], 9), [1, 2, 3, 2, 1, 2, 3, 2, 1])
    np.testing.assert_array_equal(melody.mirror_to([5.0], 3), [5.0, 5.0, 5.0])
    np.testing.assert_array_equal(melody.mirror_to([], 2), [0.0, 0.0])


def test_hold_to_cuts_or_holds_the_last_value():
    np.testing.assert_array_equal(melody.hold_to([1.0, 2.0, 3.0], 2), [1.0, 2.0])
    np.testing.assert_array_equal(melody.hold_to([1.0, 2.0], 4), [1.0, 2.0, 2.0, 2.0])
    np.testing.assert_array_equal(melody.hold_to([], 3), [0.0, 0.0, 0.0])
