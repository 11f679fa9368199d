"""Shared test setup: the repo on sys.path, a small random model for tests that need weights."""
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
BENCHMARKS = os.path.join(ROOT, "benchmarks")


def benchmarks_on_path():
    """benchmarks/ on sys.path (once), for tests of a benchmark's own functions."""
    if BENCHMARKS not in sys.path:
        sys.path.insert(0, BENCHMARKS)


def tiny_weights(path, seed=0):
    """A random-weights file in the real format (tiny config), for tests independent of training."""
    from dance_synth_addon.core import weights as W
    from dance_synth_addon.core.features import layout
    from dance_synth_addon.core.skeleton import Skeleton
    skel = Skeleton.default()
    J = len(skel.names)
    D = layout(J)["size"]
    cfg = {"fps": 30.0, "channels": 16, "code": 32, "input_kernel": 3, "res_kernel": 2, "dilations": [1, 2, 4],
           "lstm_hidden": 16, "lstm_layers": 2, "control_points": 12, "log_sigma_min": -5.0,
           "log_sigma_max": 2.0, "seed_frames": 8, "styles": ["waltz", "salsa"]}
    rng = np.random.default_rng(seed)
    tensors = {k: (rng.normal(0, 0.3, s)).astype(np.float32) for k, s in W.expected_shapes(cfg, D, 2).items()}
    from dance_synth_addon.core import features, quat
    T = 40
    rot = quat.exp(rng.normal(0, 0.2, (T, J, 3)))
    root = np.zeros((T, 3))
    root[:, 1] = 0.9
    root[:, 2] = np.linspace(0, 1, T)
    seedf = features.encode(skel, rot, root, 30.0)[:8].astype(np.float32)
    tensors["seeds"] = np.stack([seedf, seedf])
    tensors["seed_styles"] = np.array([0, 1])
    meta = {"format_version": W.FORMAT_VERSION, "config": cfg, "fps": 30.0, "skeleton": skel.to_dict(),
            "feature_layout": layout(J), "norm_mean": [0.0] * D, "norm_std": [1.0] * D, "control_scale": 1.0,
            "styles": ["waltz", "salsa"],
            # waltz with the quantiles music is matched to, salsa without (an older file's stats)
            "melody_stats": {"waltz": {"mean": 3.0, "std": 1.0, "p05": 1.5, "p95": 5.0,
                                       "quantiles": list(np.linspace(1.2, 5.6, 21) ** 1.1)},
                             "salsa": {"mean": 3.0, "std": 1.0, "p05": 1.5, "p95": 5.0}},
            "data_summary": {"note": "random test weights"}}
    W.save(path, tensors, meta)
    return path


@pytest.fixture(scope="session")
def tiny_weights_path(tmp_path_factory):
    return tiny_weights(str(tmp_path_factory.mktemp("w") / "tiny.npz"))


@pytest.fixture(scope="session")
def tiny_model(tiny_weights_path):
    from dance_synth_addon.core import synth
    return synth.Model(tiny_weights_path)


def smooth_noise_reference(keys, dim, rho, order, n, branch_at=(), src=1):
    """core.noise.SmoothNoise's draws (n, K, dim) by its recurrence, one frame at a time, on the
    white streams of default_rng(key) per take; at each frame in branch_at every take's filter
    state becomes take src's (what copy_take does there)."""
    K = len(keys)
    w = np.stack([np.random.default_rng(k).standard_normal((n + 200, dim)) for k in keys], axis=1)
    b = np.sqrt(1 - rho ** 2)
    burn = int(np.ceil(4.0 / (1.0 - rho))) if order == 2 else 0
    s1 = w[0] / b if order == 2 else w[0].copy()
    s2 = s1 / b
    out = []
    for i in range(1, burn + n + 1):
        if i - 1 - burn in branch_at:
            s1, s2 = np.repeat(s1[src:src + 1], K, 0), np.repeat(s2[src:src + 1], K, 0)
        if order == 1:
            s1 = rho * s1 + b * w[i]
            out.append(s1.copy())
        else:
            s1 = rho * s1 + w[i]
            s2 = rho * s2 + s1
            out.append(np.sqrt((1 - rho ** 2) ** 3 / (1 + rho ** 2)) * s2)
    return np.stack(out[burn:])
