"""BVH, WAV, MIDI readers: round trips, clear errors, and fuzzing (1,000 mutated or truncated
inputs each: nothing may raise but the project's own errors)."""
import struct

import numpy as np
import pytest

from dance_synth_addon.core import audio, bvh, midi, quat
from dance_synth_addon.core.errors import AudioError, BVHError, DanceSynthError, MidiError
from dance_synth_addon.core.skeleton import Skeleton, fk

N_FUZZ = 1000


def small_motion(T=20):
    rng = np.random.default_rng(3)
    skel = Skeleton.default()
    rot = quat.exp(rng.normal(0, 0.5, (T, len(skel.names), 3)))
    root = np.column_stack([np.linspace(0, 1, T), np.full(T, 0.9), np.zeros(T)])
    return skel, rot, root


def test_bvh_round_trip(tmp_path):
    skel, rot, root = small_motion()
    p = tmp_path / "a.bvh"
    bvh.write(str(p), skel, rot, root, 30.0)
    d = bvh.read(str(p))
    assert d.names == list(skel.names) and abs(d.fps - 30.0) < 1e-6
    p1, _ = fk(skel, rot, root)
    p2, _ = d.fk()
    assert np.abs(p1 - p2).max() < 1e-4  # 6 decimals in the file


def test_bvh_errors_name_file_and_line(tmp_path):
    skel, rot, root = small_motion()
    p = tmp_path / "a.bvh"
    bvh.write(str(p), skel, rot, root, 30.0)
    lines = p.read_text().splitlines()
    motion_at = lines.index("MOTION")
    bad = lines[:motion_at + 3] + [lines[motion_at + 3].rsplit(" ", 2)[0]] + lines[motion_at + 4:]
    q = tmp_path / "bad.bvh"
    q.write_text("\n".join(bad))
    with pytest.raises(BVHError, match=rf"bad\.bvh, line {motion_at + 4}: expected"):
        bvh.read(str(q))
    q.write_text("\n".join(lines[:motion_at + 8]))           # truncated
    with pytest.raises(BVHError, match="frames but has"):
        bvh.read(str(q))
    with pytest.raises(BVHError, match="cannot read"):
        bvh.read(str(tmp_path / "missing.bvh"))


def mutate(raw, rng):
    b = bytearray(raw)
    kind = rng.integers(4)
    if kind == 0 and len(b) > 1:
        return bytes(b[: rng.integers(len(b))])            # truncate
    if kind == 1:
        for _ in range(rng.integers(1, 8)):
            b[rng.integers(len(b))] = rng.integers(256)    # flip bytes
        return bytes(b)
    if kind == 2:
        i = rng.integers(len(b))
        return bytes(b[:i] + b[i + rng.integers(1, 50):])  # delete a run
    i = rng.integers(len(b))
    return bytes(b[:i] + bytes(rng.integers(0, 256, rng.integers(1, 20), dtype=np.uint8)) + b[i:])


def fuzz(raw, parse, allowed, seed):
    rng = np.random.default_rng(seed)
    ok = 0
    for _ in range(N_FUZZ):
        data = mutate(raw, rng)
        try:
            parse(data)
            ok += 1
        except allowed:
            pass
    return ok


def test_fuzz_bvh(tmp_path):
    skel, rot, root = small_motion(6)
    p = tmp_path / "a.bvh"
    bvh.write(str(p), skel, rot, root, 30.0)
    raw = p.read_bytes()
    fuzz(raw, lambda d: bvh.parse(d.decode("latin-1"), "fuzz.bvh"), BVHError, 1)


def test_wav_formats_round_trip(tmp_path):
    x = np.sin(np.linspace(0, 20, 1000)) * 0.5
    p = tmp_path / "a.wav"
    audio.write_wav(str(p), np.column_stack([x, x]), 8000)
    y, sr = audio.load(str(p))
    assert sr == 8000 and np.abs(y - x).max() < 1e-4
    # 24-bit and float32 WAVs, built by hand
    pcm24 = (np.round(x * (2 ** 23 - 1))).astype("<i4")
    b24 = b"".join(int(v).to_bytes(3, "little", signed=True) for v in pcm24)
    for tag, bits, body in ((1, 24, b24), (3, 32, x.astype("<f4").tobytes())):
        hdr = b"RIFF" + struct.pack("<I", 36 + len(body)) + b"WAVE"
        hdr += b"fmt " + struct.pack("<IHHIIHH", 16, tag, 1, 8000, 8000 * bits // 8, bits // 8, bits)
        hdr += b"data" + struct.pack("<I", len(body))
        y, _ = audio.parse_wav(hdr + body)
        assert np.abs(y - x).max() < 1e-5


def test_audio_errors(tmp_path):
    with pytest.raises(AudioError, match="no such audio file"):
        audio.load(str(tmp_path / "none.wav"))
    p = tmp_path / "junk.mp3"
    p.write_bytes(b"\x00" * 100)
    with pytest.raises(AudioError, match=r"junk\.mp3"):
        audio.load(str(p))


def test_fuzz_wav(tmp_path):
    p = tmp_path / "a.wav"
    audio.write_wav(str(p), np.sin(np.arange(400) / 5.0) * 0.3, 8000)
    fuzz(p.read_bytes(), lambda d: audio.parse_wav(d, "fuzz.wav"), AudioError, 2)


def test_fuzz_midi(tmp_path):
    p = tmp_path / "a.mid"
    midi.write_notes(str(p), [(i * 0.25, 0.2, i % 3, 60 + i, 90) for i in range(12)])
    fuzz(p.read_bytes(), lambda d: midi.parse_notes(d, "fuzz.mid"), MidiError, 3)


def test_midi_errors(tmp_path):
    with pytest.raises(MidiError, match="no MThd"):
        midi.parse_notes(b"hello world, not midi", "x.mid")
    with pytest.raises(MidiError, match="cannot read"):
        midi.read_notes(str(tmp_path / "none.mid"))


def fuzz_file(raw, read, allowed, seed, path):
    """fuzz() for readers that take a path: each mutated input is written to `path` first."""
    def parse(data):
        path.write_bytes(data)
        return read(str(path))
    return fuzz(raw, parse, allowed, seed)


def test_fuzz_melody_csv(tmp_path):
    from dance_synth_addon.core import melody
    raw = b"time_seconds,value\n" + b"".join(b"%d,%.3f\n" % (i, np.sin(i)) for i in range(30))
    fuzz_file(raw, melody.read_melody_csv, DanceSynthError, 4, tmp_path / "f.csv")
