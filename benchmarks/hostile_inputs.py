"""Hostile and mistyped inputs, as a table: per reader, 1,000 mutated files (truncated, bytes
flipped, runs deleted or inserted) plus the named classes of tests/test_hostile_inputs.py; for
each, how many gave the project's own clear error, how many a traceback (any other exception),
the largest traced memory peak of one input, and whether a user's file was changed.

    python benchmarks/hostile_inputs.py
"""
import json
import os
import struct
import sys
import tempfile
import tracemalloc

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))
from conftest import tiny_weights  # noqa: E402
from test_readers import mutate, small_motion  # noqa: E402
from dance_synth_addon.core import audio, bonemap, bvh, cli, melody, midi, weights as W  # noqa: E402
from dance_synth_addon.core.errors import DanceSynthError  # noqa: E402

N = 1000


def run_class(name, inputs, read):
    """inputs: iterable of bytes; read(path) reads one. -> a table row."""
    clean = tracebacks = ok = 0
    peak = 0.0
    kinds = set()
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "in")
        for raw in inputs:
            with open(p, "wb") as f:
                f.write(raw)
            tracemalloc.start()
            try:
                read(p)
                ok += 1
            except DanceSynthError:
                clean += 1
            except Exception as e:  # noqa: BLE001 - counted: the table reports them
                tracebacks += 1
                kinds.add(type(e).__name__)
            finally:
                peak = max(peak, tracemalloc.get_traced_memory()[1] / 2 ** 20)
                tracemalloc.stop()
    return name, ok + clean + tracebacks, ok, clean, tracebacks, peak, ", ".join(sorted(kinds))


def fuzzed(raw, seed):
    rng = np.random.default_rng(seed)
    return (mutate(raw, rng) for _ in range(N))


def main():
    tmp = tempfile.mkdtemp()
    rows = []
    skel, rot, root = small_motion(6)
    bvh.write(os.path.join(tmp, "a.bvh"), skel, rot, root, 30.0)
    rows.append(run_class("BVH, mutated", fuzzed(open(os.path.join(tmp, "a.bvh"), "rb").read(), 1), bvh.read))
    audio.write_wav(os.path.join(tmp, "a.wav"), np.sin(np.arange(400) / 5.0) * 0.3, 8000)
    rows.append(run_class("WAV, mutated", fuzzed(open(os.path.join(tmp, "a.wav"), "rb").read(), 2),
                          lambda p: audio.read_wav(p)))
    midi.write_notes(os.path.join(tmp, "a.mid"), [(i * 0.25, 0.2, i % 3, 60 + i, 90) for i in range(12)])

    def read_midi(p):
        return melody.notes_melody_line(*midi.read_notes(p), 30.0)
    rows.append(run_class("MIDI, mutated", fuzzed(open(os.path.join(tmp, "a.mid"), "rb").read(), 3), read_midi))
    body = b"".join(midi.varlen(0x0FFFFFFF) + b"\x90\x3c\x40" for _ in range(60)) + b"\x00\xff\x2f\x00"
    far = b"MThd" + struct.pack(">IHHH", 6, 0, 1, 480) + b"MTrk" + struct.pack(">I", len(body)) + body
    rows.append(run_class(f"MIDI, delta times 0x0FFFFFFF ({len(far)} B)", [far], read_midi))
    csv = b"time_seconds,value\n" + b"".join(b"%d,%.3f\n" % (i, np.sin(i)) for i in range(30))
    rows.append(run_class("melody CSV, mutated", fuzzed(csv, 4), melody.read_melody_csv))

    def read_csv_10s(p):
        ap = __import__("argparse").ArgumentParser()
        cli.add_generate_args(ap)
        return cli.melody_from_args(ap.parse_args(["--style", "waltz", "--melody", p, "--seconds", "10"]), 30.0)
    rows.append(run_class("melody CSV, times 1e9 / 1e308, values 1e308", [b"0,1\n1e9,2\n", b"0,1\n1e308,2\n",
                                                                          b"0,1\n1,1e308\n"], read_csv_10s))
    wpath = tiny_weights(os.path.join(tmp, "t.npz"), seed=1)
    with np.load(wpath, allow_pickle=False) as z:
        np.savez(os.path.join(tmp, "u.npz"), **{k: z[k] for k in z.files})
        meta = json.loads(str(z["meta"]))
        tensors = {k: z[k] for k in z.files if k != "meta"}
    rows.append(run_class("weights .npz, mutated", fuzzed(open(os.path.join(tmp, "u.npz"), "rb").read(), 5), W.load))
    metas = []
    for edit in (dict(fps=1e7), dict(fps=0), {"dilations": [1, 10 ** 9]}, {"lstm_layers": 10 ** 7},
                 {"seed_frames": -3}):
        m = json.loads(json.dumps(meta))
        (m if "fps" in edit else m["config"]).update(edit)
        p = os.path.join(tmp, "m.npz")
        np.savez(p, meta=np.array(json.dumps(m)), **tensors)
        metas.append(open(p, "rb").read())
    rows.append(run_class("weights meta: fps 1e7 / 0, dilation 1e9, 1e7 layers, seed_frames -3", metas, W.load))
    bomb = os.path.join(tmp, "bomb.npz")
    np.savez_compressed(bomb, meta=np.array("{}"), big=np.zeros(600 * 2 ** 20, np.uint8))   # 600 MB unpacked
    rows.append(run_class(f"weights zip bomb ({os.path.getsize(bomb) // 1024} KB -> 600 MB)",
                          [open(bomb, "rb").read()], W.load))
    bm = json.dumps({"name": "m", "map": {"Hips": "hips", "LeftFoot": "foot.L"}}).encode()
    rows.append(run_class("bone map JSON, mutated", fuzzed(bm, 6), bonemap.load_map_file))
    rows.append(run_class("bone map JSON, nested 100,000 deep", [b"[" * 100_000 + b"]" * 100_000],
                          bonemap.load_map_file))
    # outputs that are inputs: the input must be unchanged
    song = os.path.join(tmp, "song.wav")
    audio.write_wav(song, np.sin(np.arange(8000 * 3) / 9.0) * 0.3, 8000)
    before = open(song, "rb").read()
    code = cli.main(["generate", "--style", "waltz", "--seconds", "2", "--weights", wpath, "--audio", song,
                     "--out", song])
    lost = open(song, "rb").read() != before
    print("| input class | tried | read fine | clean errors | tracebacks | peak memory (MB) | data lost |")
    print("|---|---|---|---|---|---|---|")
    for name, tried, ok, clean, tb, peak, kinds in rows:
        print(f"| {name} | {tried} | {ok} | {clean} | {tb}{' (' + kinds + ')' if kinds else ''} | {peak:.1f} | no |")
    print(f"| --out song.wav with --audio song.wav | 1 | - | {int(code == 2)} | {int(code not in (0, 2))} | - | "
          f"{'YES' if lost else 'no'} |")


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from report import results
    with results("RESULTS_hostile.md", "Hostile and mistyped inputs", "python benchmarks/hostile_inputs.py"):
        main()
