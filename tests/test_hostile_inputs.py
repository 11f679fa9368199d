"""Small hostile files and mistyped paths: each class of input that once cost gigabytes, minutes,
a traceback or the user's own file, by name. Memory is measured with tracemalloc (numpy's
allocations are traced), never time."""
import json
import os
import struct
import subprocess
import sys
import tracemalloc
import zipfile

import numpy as np
import pytest

from conftest import ROOT, tiny_weights
from dance_synth_addon.core import audio, bonemap, bvh, cli, melody, midi, outputs, synth, weights as W
from dance_synth_addon.core.errors import AudioError, InputError, MelodyError, MidiError, WeightsError


def peak_mb(fn):
    """(result or exception, traced peak in MB) of fn()."""
    tracemalloc.start()
    try:
        try:
            out = fn()
        except Exception as e:  # noqa: BLE001 - returned to the test, which checks its type
            out = e
        return out, tracemalloc.get_traced_memory()[1] / 2 ** 20
    finally:
        tracemalloc.stop()


def midi_bytes(events, tpq=480):
    """events: (delta ticks, event bytes) -> a format-0 MIDI file."""
    body = b"".join(midi.varlen(d) + e for d, e in events) + b"\x00\xff\x2f\x00"
    return b"MThd" + struct.pack(">IHHH", 6, 0, 1, tpq) + b"MTrk" + struct.pack(">I", len(body)) + body


# ---- MIDI ----

def test_midi_huge_delta_times_are_refused_before_allocating(tmp_path):
    raw = midi_bytes([(0x0FFFFFFF, b"\x90\x3c\x40")] * 60)        # under 1 KB, notes ~ 500 days apart
    assert len(raw) < 1024
    p = tmp_path / "far.mid"
    p.write_bytes(raw)
    res, mb = peak_mb(lambda: melody.notes_melody_line(*midi.read_notes(str(p)), 30.0))
    assert isinstance(res, MidiError) and "far.mid" in str(res) and "3 hours" in str(res)
    assert mb < 5


def test_midi_tempo_map_is_linear_and_exact():
    """10,000 tempo events (the quadratic case) give the same times as a direct sum; past the cap: refused."""
    rng = np.random.default_rng(0)
    tempos = rng.integers(300_000, 700_000, 10_000)
    ev = []
    for k, us in enumerate(tempos):
        ev.append((0 if k == 0 else 120, b"\xff\x51\x03" + int(us).to_bytes(3, "big")))
        ev.append((0, b"\x90\x3c\x40"))
    times, _ = midi.parse_notes(midi_bytes(ev), "tempo.mid")
    expect = np.concatenate([[0.0], np.cumsum(120 * tempos[:-1] / 1e6 / 480)])
    assert np.allclose(times, expect, rtol=0, atol=1e-6)
    many = [(1, b"\xff\x51\x03" + (500000).to_bytes(3, "big"))] * (midi.MAX_TEMPO_EVENTS + 1) + [(0, b"\x90\x3c\x40")]
    with pytest.raises(MidiError, match="tempo events"):
        midi.parse_notes(midi_bytes(many), "many.mid")


# ---- melody CSV ----

@pytest.mark.parametrize("rows,msg", [("0,1\n1e9,2\n", "3 hours"), ("0,1\n1e308,2\n", "3 hours"),
                                      ("0,1\n1,1e308\n", "beyond"), ("0,1\n1,inf\n", "NaN or infinite")])
def test_melody_csv_claims_are_bounded(tmp_path, rows, msg):
    p = tmp_path / "m.csv"
    p.write_text(rows)
    res, mb = peak_mb(lambda: cli.melody_from_args(cli_args("--melody", str(p), "--seconds", "10"), 30.0))
    assert isinstance(res, MelodyError) and msg in str(res) and "m.csv" in str(res)
    assert mb < 5


def cli_args(*argv):
    ap = __import__("argparse").ArgumentParser()
    cli.add_generate_args(ap)
    return ap.parse_args(["--style", "waltz", *argv])


# ---- weights ----

def test_weights_zip_bomb_is_refused_by_its_unpacked_size(tmp_path, monkeypatch):
    monkeypatch.setattr(W, "_MAX_UNPACKED", 4 * 2 ** 20)
    p = tmp_path / "bomb.npz"
    np.savez_compressed(str(p), meta=np.array("{}"), big=np.zeros(2 ** 21, np.float32))   # 8 MB -> 8 KB
    assert os.path.getsize(p) < 100_000
    res, mb = peak_mb(lambda: W.load(str(p)))
    assert isinstance(res, WeightsError) and "unpacks to 8 MB" in str(res)
    assert mb < 2


def test_weights_npy_header_claiming_more_than_its_bytes_is_refused(tmp_path):
    p = tmp_path / "claim.npz"
    hdr = "{'descr': '<f4', 'fortran_order': False, 'shape': (1000000000000,), }"
    npy = b"\x93NUMPY\x01\x00" + struct.pack("<H", 118) + hdr.ljust(117).encode() + b"\n" + b"\0" * 64
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("meta.npy", npy)
    res, mb = peak_mb(lambda: W.load(str(p)))
    assert isinstance(res, WeightsError) and "claims" in str(res)
    assert mb < 2


@pytest.mark.parametrize("edit,msg", [
    (lambda m: m.update(fps=1e7), "fps must be"),
    (lambda m: m.update(fps=0), "fps must be"),
    (lambda m: m["config"].update(dilations=[1, 10 ** 9]), "dilations must be"),
    (lambda m: m["config"].update(lstm_layers=10 ** 7), "lstm_layers must be"),
    (lambda m: m["config"].update(seed_frames=-3), "seed_frames must be"),
    (lambda m: m["config"].update(channels=True), "channels must be"),
    (lambda m: m["config"].update(log_sigma_max=float("nan")), "log_sigma"),
    (lambda m: m.update(styles=["waltz"] * 100), "styles must be"),
    (lambda m: m.update(sampling=[1, 2]), "sampling is not an object"),
    (lambda m: m.update(sampling={"stage_radius": {"polka": 1.2}}), "stage_radius"),
    (lambda m: m.update(sampling={"stage_radius": {"salsa": -1}}), "stage_radius"),
    (lambda m: m.update(sampling={"stage_radius": {"salsa": float("inf")}}), "stage_radius"),
    (lambda m: m.update(sampling={"jitter_share": {"salsa": 2.0}}), "jitter_share"),
    (lambda m: m.update(sampling={"jitter_share": {"salsa": float("nan")}}), "jitter_share"),
    (lambda m: m.update(sampling={"jitter_share": []}), "jitter_share"),
    (lambda m: m.update(sampling={"pin_strength": {"salsa": 1.5}}), "pin_strength"),
    (lambda m: m.update(sampling={"reread_temperature": {"salsa": 0.0}}), "reread_temperature"),
    (lambda m: m.update(sampling={"reread_temperature": {"salsa": float("nan")}}), "reread_temperature"),
    (lambda m: m.update(sampling={"pin_strength": {"salsa": "firm"}}), "pin_strength"),
])
def test_weights_meta_fields_are_range_checked(tmp_path, tiny_weights_path, edit, msg):
    with np.load(tiny_weights_path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        tensors = {k: z[k] for k in z.files if k != "meta"}
    edit(meta)
    p = str(tmp_path / "bad.npz")
    np.savez(p, meta=np.array(json.dumps(meta)), **tensors)
    res, mb = peak_mb(lambda: W.load(p))
    assert isinstance(res, WeightsError) and msg in str(res) and "bad.npz" in str(res)
    assert mb < 20


def test_exploding_weights_are_an_error_not_a_nan_file(tmp_path):
    src = tiny_weights(str(tmp_path / "t.npz"), seed=2)
    t, meta = W.load(src)
    t = {k: (v * 1e30 if k.startswith("head.") else v) for k, v in t.items()}
    big = str(tmp_path / "x1e30.npz")
    W.save(big, t, meta)
    with pytest.raises(WeightsError, match="non-finite"):
        synth.generate("waltz", 2.0, model=synth.Model(big))
    out = tmp_path / "t.bvh"
    code = cli.main(["generate", "--style", "waltz", "--seconds", "2", "--weights", big, "--out", str(out),
                     "--json", str(tmp_path / "s.json")])
    assert code == 2 and not out.exists() and not (tmp_path / "s.json").exists()


# ---- audio ----

def write_long_wav(path, seconds, rate=44100, ch=2):
    """A 16-bit WAV of `seconds` (silence with a click per second), written in pieces."""
    n = int(seconds * rate)
    with open(path, "wb") as f:
        f.write(b"RIFF" + struct.pack("<I", 36 + n * 2 * ch) + b"WAVE")
        f.write(b"fmt " + struct.pack("<IHHIIHH", 16, 1, ch, rate, rate * 2 * ch, 2 * ch, 16))
        f.write(b"data" + struct.pack("<I", n * 2 * ch))
        sec = np.zeros((rate, ch), "<i2")
        sec[:100] = 8000
        for _ in range(int(seconds)):
            f.write(sec.tobytes())


def test_wav_reads_only_what_is_used_in_float32(tmp_path):
    p = str(tmp_path / "long.wav")
    write_long_wav(p, 120)                                      # 21 MB on disk
    (y, sr), mb = peak_mb(lambda: audio.load(p, max_seconds=10))
    assert sr == 44100 and len(y) == 10 * 44100 and y.dtype == np.float32
    assert mb < 10                                              # 1.8 MB of samples + one chunk (numpy 2: 6.7)
    (y, _), mb = peak_mb(lambda: audio.load(p))
    assert len(y) == 120 * 44100
    assert mb < 1.3 * y.nbytes / 2 ** 20 + 5                    # the output, not 5x the file


def test_wav_with_data_before_fmt_and_misleading_messages(tmp_path):
    x = (np.sin(np.arange(8000) / 7.0) * 0.4).astype(np.float32)
    body = (x * 32767).astype("<i2").tobytes()
    raw = b"RIFF" + struct.pack("<I", 36 + len(body)) + b"WAVE" + b"data" + struct.pack("<I", len(body)) + body
    raw += b"fmt " + struct.pack("<IHHIIHH", 16, 1, 1, 8000, 16000, 2, 16)
    y, sr = audio.parse_wav(raw, "late_fmt.wav")
    assert sr == 8000 and np.abs(y - x).max() < 1e-4
    empty = tmp_path / "empty.wav"
    empty.write_bytes(b"")
    with pytest.raises(AudioError, match="empty"):
        audio.load(str(empty))
    with pytest.raises(AudioError, match="is a folder"):
        audio.load(str(tmp_path))


# ---- outputs never destroy inputs ----

@pytest.fixture()
def song(tmp_path):
    p = tmp_path / "song.wav"
    audio.write_wav(str(p), np.sin(np.arange(8000 * 3) / 9.0) * 0.3, 8000)
    return p


def run_cli(*argv, weights):
    return cli.main(["generate", "--style", "waltz", "--seconds", "2", "--weights", weights, *argv])


def test_an_output_that_is_an_input_is_refused(tmp_path, song, tiny_weights_path, capsys):
    before = song.read_bytes()
    assert run_cli("--audio", str(song), "--out", str(song), weights=tiny_weights_path) == 2
    assert "is an input" in capsys.readouterr().err and song.read_bytes() == before
    # the same file through another spelling of its path
    alias = os.path.join(str(tmp_path), ".", "song.wav")
    assert run_cli("--audio", str(song), "--out", alias, weights=tiny_weights_path) == 2
    assert song.read_bytes() == before
    x = tmp_path / "x.bvh"
    assert run_cli("--out", str(x), "--json", str(x), weights=tiny_weights_path) == 2
    assert "also the --out" in capsys.readouterr().err and not x.exists()
    assert run_cli("--out", tiny_weights_path, weights=tiny_weights_path) == 2


@pytest.mark.parametrize("where,msg", [("folder", "is a folder"), ("under_file", "is a file, not a folder")])
def test_unwritable_outputs_fail_before_generating(tmp_path, tiny_weights_path, capsys, where, msg, monkeypatch):
    (tmp_path / "plain").write_text("x")
    out = {"folder": tmp_path, "under_file": tmp_path / "plain" / "t.bvh"}[where]
    monkeypatch.setattr(synth, "generate", lambda *a, **k: pytest.fail("generated before checking outputs"))
    assert run_cli("--out", str(out), weights=tiny_weights_path) == 2
    assert msg in capsys.readouterr().err


def test_failed_write_leaves_the_old_file_and_no_temp(tmp_path, monkeypatch):
    p = tmp_path / "take.bvh"
    p.write_text("the animator's old take")
    from dance_synth_addon.core.skeleton import Skeleton
    sk = Skeleton.default()
    rot = np.tile(np.array([1.0, 0, 0, 0]), (5, len(sk.names), 1))
    root = np.zeros((5, 3))

    def disk_full(*a, **k):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(np, "savetxt", disk_full)
    with pytest.raises(OSError):
        bvh.write(str(p), sk, rot, root, 30.0)
    assert p.read_text() == "the animator's old take"
    assert sorted(os.listdir(tmp_path)) == ["take.bvh"]
    monkeypatch.undo()
    bvh.write(str(p), sk, rot, root, 30.0)
    assert p.read_text().startswith("HIERARCHY") and oct(os.stat(p).st_mode & 0o777) != "0o600"


def test_outputs_check_is_quiet_for_new_files(tmp_path):
    outputs.check([("--out", str(tmp_path / "new" / "deeper" / "t.bvh")), ("--json", None)],
                  [str(tmp_path / "song.wav")])


# ---- bone maps ----

def test_deeply_nested_bone_map_is_a_clear_error(tmp_path):
    p = tmp_path / "deep.json"
    p.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InputError, match="deep.json"):
        bonemap.load_map_file(str(p))


# ---- a seed is a seed ----

def test_take_is_the_same_alone_in_a_batch_and_by_number(tiny_model):
    batch = synth.generate("waltz", 6.0, seed=11, takes=3, model=tiny_model)
    alone = synth.generate("waltz", 6.0, seed=11, takes=1, model=tiny_model)[0]
    second = synth.generate("waltz", 6.0, seed=11, takes=3, take=2, model=tiny_model)
    assert len(second) == 1 and second[0].take == 1 and second[0].name == batch[1].name
    assert np.array_equal(batch[0].local_rot, alone.local_rot) and np.array_equal(batch[0].root_pos, alone.root_pos)
    assert np.array_equal(batch[1].local_rot, second[0].local_rot)
    assert not np.allclose(batch[0].root_pos, batch[1].root_pos)


def test_seeds_do_not_alias(tiny_model):
    a = synth.generate("waltz", 3.0, seed=5, model=tiny_model)[0]
    b = synth.generate("waltz", 3.0, seed=2 ** 32 + 5, model=tiny_model)[0]
    assert not np.allclose(a.root_pos, b.root_pos)


_TAKE_SCRIPT = """
import sys, numpy as np
sys.path.insert(0, {root!r})
from dance_synth_addon.core import synth
ms = synth.generate("waltz", 60.0, seed=3, takes={takes}, take={take}, melody=np.linspace(0, 1, 1800) ** 2,
                    melody_source="curve")
np.savez({out!r}, rot=ms[0].local_rot, root=ms[0].root_pos)
"""


@pytest.mark.skipif(not __import__("dance_synth_addon.core.blas", fromlist=["x"]).pinned_ok(),
                    reason="numpy's BLAS is not OpenBLAS here: its thread count cannot be pinned")
def test_bundled_take_is_the_same_under_one_and_two_threads_and_in_a_batch(tmp_path):
    """60 s with the bundled weights: take 2 of 3 under 2 BLAS threads, take 2 alone under 1."""
    outs = []
    for threads, takes, take in ((1, 1, 2), (2, 3, 2)):
        out = str(tmp_path / f"t{threads}.npz")
        env = {**os.environ, "OPENBLAS_NUM_THREADS": str(threads), "OMP_NUM_THREADS": str(threads)}
        subprocess.run([sys.executable, "-c", _TAKE_SCRIPT.format(root=ROOT, takes=takes, take=take, out=out)],
                       check=True, env=env)
        outs.append(np.load(out))
    a, b = outs
    from dance_synth_addon.core import quat
    ea = quat.to_euler_degrees(a["rot"], "ZXY")
    eb = quat.to_euler_degrees(b["rot"], "ZXY")
    assert np.abs(a["root"] - b["root"]).max() < 1e-3
    assert np.abs(((ea - eb) + 180) % 360 - 180).max() < 1e-3


_FLAC_SCRIPT = """
import bpy, aud, numpy as np, sys
snd = aud.Sound.buffer((np.sin(np.arange(22050 * 3) / 9.0) * 0.3).astype(np.float32)[:, None], 22050)
snd.write(sys.argv[-1], 22050, aud.CHANNELS_MONO, aud.FORMAT_S16, aud.CONTAINER_FLAC, aud.CODEC_FLAC)
"""


def test_flac_decodes_from_the_core_command_line_with_the_bpy_wheel(tmp_path):
    """`aud` exists only after `import bpy`: the core CLI imports it itself for non-WAV audio."""
    pytest.importorskip("bpy")
    flac = str(tmp_path / "song.flac")
    subprocess.run([sys.executable, "-c", _FLAC_SCRIPT, flac], check=True)
    out = tmp_path / "t.bvh"
    r = subprocess.run([sys.executable, "-m", "dance_synth_addon.core", "generate", "--audio", flac, "--style",
                        "waltz", "--out", str(out)], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "90 frames" in r.stdout and out.exists()


def test_fuzz_bone_maps(tmp_path):
    """1,000 mutated bone-map files: InputError or a valid map, nothing else."""
    from test_readers import fuzz_file
    raw = json.dumps({"name": "m", "map": {"Hips": "hips", "Spine": "spine", "LeftFoot": "foot.L"},
                      "properties": {"thigh.L": {"ik_fk": 1.0}}, "parents": {"a": "b"}}).encode()
    fuzz_file(raw, bonemap.load_map_file, InputError, 9, tmp_path / "m.json")


@pytest.mark.skipif(not __import__("dance_synth_addon.core.blas", fromlist=["x"]).pinned_ok(),
                    reason="numpy's BLAS is not OpenBLAS here")
def test_blas_core_name_is_the_kernel_threadpoolctl_reports():
    """The kernels a take's floats depend on (benchmarks print them), read as threadpoolctl does."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from dance_synth_addon.core import blas
    arch = {i.get("architecture") for i in threadpoolctl.threadpool_info() if i["internal_api"] == "openblas"}
    assert blas.core_name() in arch and blas.core_name() != "unknown"
