"""Inference speed and memory: numpy streaming TC-LSTM vs torch eager step-by-step, same weights.

    python benchmarks/inference.py [--weights PATH] [--long-minutes 20]

Prints a table: frames/s and real-time factor for 60 s of dance at the model rate (1 and 4
takes), time per step, peak memory, time to load the weights; and the memory of a long dance.
Runs on one core (BLAS threads pinned to 1 before numpy loads). Never asserts a time.
"""
import os

for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[v] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402

import numpy as np  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from dance_synth_addon.core import beatpick, beats as beats_mod, synth, weights as W  # noqa: E402


def draws(ms):
    """Takes sampled for these Motions: a take whose start popped was drawn again (Clean Start)."""
    return sum(len(m.info.get("seam_draws", [0])) for m in ms)


def finite(m):
    """A Motion's rotations and root path are all finite."""
    return bool(np.all(np.isfinite(m.local_rot)) and np.all(np.isfinite(m.root_pos)))


def numpy_run(model, seconds, takes, melody=None, foot_lock=False, beats=None, style=None):
    """-> (seconds, takes sampled) of one generate() call (style: the model's first)."""
    t0 = time.perf_counter()
    ms = synth.generate(style or model.styles[0], seconds, seed=0, takes=takes, model=model, melody=melody,
                        foot_lock=foot_lock, beats=beats, beat_sync=1.0 if beats is not None else 0.0)
    return time.perf_counter() - t0, draws(ms)


def matmul_floor(model, n):
    """Seconds for only the step's matrix products (net.products(): d input rows every d frames), n
    steps: the memory-bandwidth floor of a step, whatever numpy does around them. Also the weight
    bytes read per step and the products per step, both averaged over frames."""
    prods = model.net.products()
    xs = [np.ones((d, w.shape[0]), np.float32) for w, d in prods]
    outs = [np.empty((d, w.shape[1]), np.float32) for w, d in prods]
    every = [(d, d - 1) for _, d in prods]
    t0 = time.perf_counter()
    for t in range(n):
        for x, (w, _), o, (d, last) in zip(xs, prods, outs, every):
            if t % d == last:
                np.dot(x, w, out=o)        # as the step calls them
    return (time.perf_counter() - t0, sum(w.nbytes / d for w, d in prods), sum(1 / d for _, d in prods))


def numpy_steps_only(model, n, takes):
    net = model.net
    state = net.init_state(takes)
    x = np.zeros((takes, net.D), np.float32)
    cond = np.zeros((1, n, net.cond_dim), np.float32)
    cts = net.cond_terms(cond)[0]
    t0 = time.perf_counter()
    for t in range(n):
        mu, ls, lg = net.step(state, x, cts[t][None])
        x[:, :-2] = mu
    return time.perf_counter() - t0


def torch_steps(tensors, meta, n, takes):
    import torch
    torch.set_num_threads(1)
    from training.model import from_weights
    m = from_weights(tensors, meta)
    cfg = m.cfg
    D = m.feat_dim
    # receptive field of the encoder: the window an eager step must re-run
    R = 2 * (cfg.input_kernel - 1) + sum((cfg.res_kernel - 1) * d for d in cfg.dilations) + 1
    hist = torch.zeros(takes, R, D)
    cond = torch.zeros(takes, R, m.cond_dim)
    state = None
    t0 = time.perf_counter()
    with torch.no_grad():
        for t in range(n):
            code = m.encode(hist, cond)[:, -1:]
            y, state = m.lstm(code, state)
            out = m.head(y)[:, 0]
            nxt = torch.cat([out[:, :D - 2], torch.zeros(takes, 2)], dim=1)
            hist = torch.cat([hist[:, 1:], nxt[:, None]], dim=1)
    return time.perf_counter() - t0, R


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", default=W.DEFAULT_PATH)
    ap.add_argument("--long-minutes", type=float, default=20.0)  # the 20-minute song of issue 4
    ap.add_argument("--seconds", type=float, default=60.0)
    a = ap.parse_args()
    t0 = time.perf_counter()
    tensors, meta = W.load(a.weights)
    load_s = time.perf_counter() - t0
    model = synth.Model(a.weights)
    fps = model.fps
    n = int(a.seconds * fps)
    rows = []
    for takes in (1, 4):
        dt, n_drawn = min(numpy_run(model, a.seconds, takes) for _ in range(3))   # best of 3, without tracemalloc (it slows numpy)
        tracemalloc.start()
        numpy_run(model, a.seconds, takes)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        steps = min(numpy_steps_only(model, n, takes) for _ in range(3))
        try:
            tt, R = torch_steps(tensors, meta, n, takes)
        except ImportError:
            tt, R = float("nan"), 0
        rows.append((takes, dt, steps, tt, peak, n_drawn))
    line = np.sin(np.arange(n) / 40.0)
    t_mel, n_mel = min(numpy_run(model, a.seconds, 1, melody=line, foot_lock=True) for _ in range(3))
    grid = beats_mod.grid(120.0, a.seconds)
    t_beat, _ = min(numpy_run(model, a.seconds, 1, melody=line, foot_lock=True, beats=grid) for _ in range(3))
    reread = {st: min(numpy_run(model, a.seconds, 1, foot_lock=True, style=st)[0] for _ in range(3))
              for st in sorted(model.reread_temperature)}
    floor, nbytes, nmat = min(matmul_floor(model, n) for _ in range(3))
    print(f"weights: {os.path.relpath(a.weights, ROOT)} ({os.path.getsize(a.weights) / 2**20:.1f} MB), "
          f"load + validate {load_s * 1000:.0f} ms; model rate {fps:g} fps; {a.seconds:g} s = {n} frames; 1 core")
    print()
    print("| takes | generate() total s | real-time factor | numpy ms/step | torch eager ms/step | numpy vs torch | peak MB (numpy) |")
    print("|---|---|---|---|---|---|---|")
    for takes, dt, steps, tt, peak, _ in rows:
        print(f"| {takes} | {dt:.2f} | {a.seconds * takes / dt:.0f}x | {steps / n * 1000:.3f} | {tt / n * 1000:.3f} | "
              f"{tt / steps:.1f}x faster | {peak / 2**20:.0f} |")
    print(f"\nSampled takes (a take whose start pops is drawn again): {rows[0][5]} for 1 take, {rows[1][5]} for 4.")
    print(f"\ntorch eager re-runs the encoder over its {R}-frame receptive field each step; numpy streams (ring buffers).")
    print(f"\n1 take with a melody line and foot lock (what the panel runs): {t_mel:.2f} s, "
          f"{a.seconds / t_mel:.0f}x real time ({n_mel} draw{'s' if n_mel > 1 else ''}).")
    print(f"The same with Beat Sync on 120 BPM beats ({beatpick.CANDIDATES} candidates picked on the beat, core/beatpick.py, "
          f"then the nudge; what the panel runs with a song): {t_beat:.2f} s.")
    if reread:
        print("Styles whose sampled frames are re-read (core/features.py rederive, once per frame), 1 take: "
              + ", ".join(f"{st} {dt:.2f} s" for st, dt in reread.items()) + ".")
    print(f"Matrix products alone ({nmat:.1f} per step, {nbytes / 1e6:.1f} MB of weights per step): {floor:.2f} s for {n} steps "
          f"({floor / n * 1000:.3f} ms/step, {nbytes * n / floor / 1e9:.0f} GB/s): the floor of one take at this model size.")
    secs = a.long_minutes * 60
    curve = np.sin(np.arange(int(secs * fps)) / 40.0)
    t0 = time.perf_counter()
    m = synth.generate(model.styles[0], secs, seed=1, model=model, melody=curve)[0]
    dt = time.perf_counter() - t0
    tracemalloc.start()
    synth.generate(model.styles[0], secs, seed=1, model=model, melody=curve)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    print(f"\n{a.long_minutes:g}-minute dance with a melody: {dt:.1f} s, peak traced memory {peak / 2**20:.0f} MB "
          f"({peak / m.frames / 1024:.1f} KB per frame: output arrays grow with length, model state is constant); "
          f"finite: {finite(m)}; root height {m.root_pos[:, 1].min():.2f}..{m.root_pos[:, 1].max():.2f} m; "
          f"{draws([m])} draw{'s' if draws([m]) > 1 else ''}")
    # the same with Beat Sync on a steady 120 BPM: its candidates are sampled side by side (no
    # tracemalloc: it would slow the 4 rows' steps for minutes; the resident peak instead)
    t0 = time.perf_counter()
    m = synth.generate(model.styles[0], secs, seed=1, model=model, melody=curve, beats=beats_mod.grid(120.0, secs),
                       beat_sync=1.0)[0]
    dt = time.perf_counter() - t0
    print(f"The same with Beat Sync on 120 BPM beats: {dt:.1f} s ({m.info.get('beat_picks', 0)} picks among "
          f"{m.info.get('beat_candidates', 1)} candidates), process peak resident memory {peak_rss_mb():.0f} MB; finite: {finite(m)}")


def peak_rss_mb():
    """The process's peak resident set so far (MB; Linux reports KB)."""
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from report import results
    with results("RESULTS_inference.md", "Inference speed", "python benchmarks/inference.py " + " ".join(sys.argv[1:])):
        main()
