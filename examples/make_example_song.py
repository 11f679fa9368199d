"""Synthesises the project's own example song (drums + bass, 40 s at 112 BPM, with a quiet intro,
a build, a break and a loud ending) as examples/example_song.wav and the same notes as
examples/example_song.mid. Deterministic: running it again gives the same bytes.

    python examples/make_example_song.py
"""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from dance_synth_addon.core.audio import write_wav  # noqa: E402
from dance_synth_addon.core.midi import write_notes  # noqa: E402

SR = 22050
BPM = 112.0
BARS = 18          # 18 bars of 4/4 at 112 BPM = 38.6 s
BEAT = 60.0 / BPM


def section_gain(bar):
    if bar < 2:
        return 0.35     # intro
    if bar < 8:
        return 0.35 + 0.65 * (bar - 2) / 6.0   # build
    if bar < 10:
        return 0.3      # break
    return 1.0          # full


def main(out_dir=os.path.dirname(os.path.abspath(__file__))):
    rng = np.random.default_rng(7)
    n = int(BARS * 4 * BEAT * SR) + SR
    y = np.zeros(n)
    notes = []   # (start_s, dur_s, channel, pitch, velocity)

    def add(start, sig):
        i = int(start * SR)
        j = min(n, i + len(sig))
        y[i:j] += sig[: j - i]

    t_k = np.arange(int(0.35 * SR)) / SR
    kick = np.sin(2 * np.pi * (50 + 90 * np.exp(-t_k * 25)) * t_k) * np.exp(-t_k * 9)
    t_s = np.arange(int(0.2 * SR)) / SR
    snare_noise = rng.normal(size=t_s.size)
    snare = (0.6 * snare_noise + 0.4 * np.sin(2 * np.pi * 190 * t_s)) * np.exp(-t_s * 22)
    t_h = np.arange(int(0.05 * SR)) / SR
    hat = np.diff(np.concatenate([[0], rng.normal(size=t_h.size)])) * np.exp(-t_h * 80)
    bass_line = [40, 40, 43, 45, 40, 40, 47, 45]     # E2 riff, MIDI pitches

    for bar in range(BARS):
        g = section_gain(bar)
        for beat in range(4):
            t0 = (bar * 4 + beat) * BEAT
            if bar >= 8 and bar < 10:   # break: bass only on 1 and 3
                pass
            else:
                if beat in (0, 2) or (bar >= 10 and beat == 3):
                    add(t0, 0.9 * g * kick)
                    notes.append((t0, 0.1, 9, 36, int(40 + 80 * g)))
                if beat in (1, 3) and bar >= 2:
                    add(t0, 0.5 * g * snare)
                    notes.append((t0, 0.1, 9, 38, int(30 + 80 * g)))
                for e in (0.0, 0.5):
                    if bar >= 4 or e == 0.0:
                        add(t0 + e * BEAT, 0.25 * g * hat)
                        notes.append((t0 + e * BEAT, 0.05, 9, 42, int(20 + 60 * g)))
            if beat in (0, 2) or bar >= 10:
                pitch = bass_line[(bar * 2 + beat // 2) % len(bass_line)]
                f = 440.0 * 2 ** ((pitch - 69) / 12)
                dur = BEAT * (0.9 if bar >= 10 else 1.8)
                tb = np.arange(int(dur * SR)) / SR
                env = np.minimum(1, tb * 200) * np.exp(-tb * 2.5)
                sig = env * (np.sin(2 * np.pi * f * tb) + 0.3 * np.sin(4 * np.pi * f * tb))
                add(t0, 0.35 * (0.5 + 0.5 * g) * sig)
                notes.append((t0, dur, 0, pitch, int(50 + 60 * g)))
    y = y / max(1e-9, np.abs(y).max()) * 0.9
    write_wav(os.path.join(out_dir, "example_song.wav"), y, SR)
    write_notes(os.path.join(out_dir, "example_song.mid"), sorted(notes))
    print(f"wrote example_song.wav ({n / SR:.1f} s at {BPM:g} BPM) and example_song.mid ({len(notes)} notes)")


if __name__ == "__main__":
    main()
