"""training/finetune_control.py on the tiny random model: the torch pass re-derives the numpy take it
learns from, the loss is finite, it resumes, and it exports a weights file the runtime loads."""
import json
import os

import numpy as np
import pytest

pytest.importorskip("torch", reason="the fine-tuner needs torch")
from training import data as data_mod  # noqa: E402

if not os.path.isdir(data_mod.DATA_DIR):
    pytest.skip(f"training data not found at {data_mod.DATA_DIR}", allow_module_level=True)


def rows(run):
    with open(os.path.join(run, "finetune.log")) as f:
        return [json.loads(x) for x in f if x.startswith("{")]


def test_finetune_runs_resumes_and_exports(tiny_weights_path, tmp_path):
    from training import finetune_control as FT
    from dance_synth_addon.core import synth
    run = str(tmp_path / "ft")
    args = ["--run-dir", run, "--weights", tiny_weights_path, "--limit-seqs", "14", "--own-batch", "2",
            "--eval-every", "2", "--max-iterations", "2", "--music-share", "1.0", "--music-map", "rank"]
    FT.main(args)    # every controlled take requests a song line (14 sequences reach DANCE_W_15, which has audio)
    r = rows(run)
    assert [x["iteration"] for x in r] == [1, 2]
    assert all(x["music_takes"] == 2 for x in r), r
    for x in r:
        # the sampled frames rebuilt in torch (mean + spread x the same draws) are the numpy take's
        assert x["torch_numpy_gap"] < 1e-3, x
        assert np.isfinite(x["melody"]) and x["melody"] >= 0 and np.isfinite(x["nll"])
    assert np.isfinite(r[-1]["quick_r"]) and np.isfinite(r[-1]["val_nll"])
    FT.main(args + ["--random-share", "1.0"])       # resumes from last.pt; random (control off) takes
    r = rows(run)
    assert [x["iteration"] for x in r][-2:] == [3, 4]
    assert [x["control"] for x in r] == [True, True, False, False]
    assert all(x["torch_numpy_gap"] < 1e-3 and np.isfinite(x["melody"]) for x in r[-2:])
    out = str(tmp_path / "ft.npz")
    FT.main(["--run-dir", run, "--weights", tiny_weights_path, "--export", out])
    m = synth.Model(out)
    ft = m.meta["training"]["finetune_control"]
    assert ft["iterations"] == 4 and ft["own_batch"] == 2 and ft["music_share"] == 1.0       # the run's settings, not the export command's
    assert ft["music_map"] == "rank"
    assert synth.generate("salsa", 1.0, model=m)[0].frames == 30


def test_music_requests_map_as_asked(tiny_weights_path):
    """--music-map linear keeps the shipped recipe (fit_to_style); rank maps as synthesis maps music."""
    from training import finetune_control as FT
    from dance_synth_addon.core import melody, synth
    rt = synth.Model(tiny_weights_path)
    song = np.abs(np.sin(np.arange(FT.WINDOW + 50) / 7.0)) ** 3
    for mapping, fit in (("linear", melody.fit_to_style), ("rank", melody.match_to_style)):
        rng = np.random.default_rng(0)
        got = FT.music_requests(rt, "waltz", [song], 1, 1.0, rng, mapping)[0]
        rng = np.random.default_rng(0)
        rng.integers(1), rng.random()                       # the same draws: which song, whether music
        s = int(rng.integers(len(song) - FT.WINDOW))
        assert np.allclose(got, fit(song[s:s + FT.WINDOW], rt.melody_stats["waltz"]))


def test_own_takes_distillation(tiny_weights_path, tmp_path):
    """The teacher's KL is 0 where the model is the teacher and > 0 after it has moved; a run with
    --teacher logs it and exports the teacher's name."""
    from conftest import tiny_weights
    from training import finetune_control as FT
    from training.model import from_weights, load_teacher
    from dance_synth_addon.core import synth, weights as wmod
    t, meta = wmod.load(tiny_weights_path)
    rt = synth.Model(tiny_weights_path)
    seqs = [{"x": np.zeros((300, rt.D), np.float32), "melody": np.full(300, 3.0)}]
    X, C, E, _ = FT.own_takes(rt, seqs, [(0, 0), (0, 10)], "waltz", 0, control=False)
    model = from_weights(t, meta)
    same = load_teacher(tiny_weights_path, meta["norm_mean"], meta["norm_std"])
    other = load_teacher(tiny_weights(str(tmp_path / "other.npz"), seed=1), meta["norm_mean"], meta["norm_std"])
    out = FT.own_outputs(model, X, C)
    assert abs(float(FT.own_distill_loss(*out, same, X, C, rt.seed_frames))) < 1e-6
    assert float(FT.own_distill_loss(*out, other, X, C, rt.seed_frames)) > 0.1
    run = str(tmp_path / "ft")
    FT.main(["--run-dir", run, "--weights", tiny_weights_path, "--limit-seqs", "14", "--own-batch", "2",
             "--eval-every", "5", "--max-iterations", "2", "--teacher", tiny_weights_path, "--lr", "1e-2"])
    r = rows(run)
    assert r[0]["own_kl"] < 1e-6 < r[1]["own_kl"]          # the first step starts at the teacher, then moves
    out_path = str(tmp_path / "ft.npz")
    FT.main(["--run-dir", run, "--weights", tiny_weights_path, "--export", out_path])
    assert synth.Model(out_path).meta["training"]["finetune_control"]["teacher"] == os.path.basename(tiny_weights_path)


def test_foot_loss_is_the_pfc_of_the_own_takes_and_a_step_lowers_it(tiny_weights_path, tmp_path):
    """foot_loss is evaluate.pfc of the decoded own takes (as the numpy decode sees them); a gradient
    step on it alone lowers it; a run with --foot-weight logs it and exports the weight."""
    import torch
    from training import evaluate, finetune_control as FT
    from training.model import from_weights
    from dance_synth_addon.core import features, synth, weights as wmod
    from dance_synth_addon.core.skeleton import fk
    t, meta = wmod.load(tiny_weights_path)
    rt = synth.Model(tiny_weights_path)
    rng = np.random.default_rng(0)
    seqs = [{"x": rng.normal(0, 0.3, (300, rt.D)).astype(np.float32), "melody": np.full(300, 3.0)}]
    X, C, E, _ = FT.own_takes(rt, seqs, [(0, 0), (0, 10)], "waltz", 0, control=False)
    model = from_weights(t, meta)
    loss = FT.foot_loss(rt, FT.own_sample(rt, FT.own_outputs(model, X, C), E))
    S, Dc = rt.seed_frames, rt.D - 2
    want = []
    for b in range(2):
        x = np.zeros((X.shape[1] - S, rt.D))
        x[:, :Dc] = X[b, S:, :Dc] * rt.std[:Dc] + rt.mean[:Dc]
        rot, root, _ = features.decode(rt.skel, x)
        want.append(evaluate.pfc(rt.skel, fk(rt.skel, rot, root)[0], rt.fps))
    assert abs(float(loss.detach()) - np.mean(want)) < 1e-3 * np.mean(want)
    opt = torch.optim.SGD(model.parameters(), lr=1e-3 / max(float(loss.detach()), 1e-6))
    loss.backward()
    opt.step()
    with torch.no_grad():
        after = FT.foot_loss(rt, FT.own_sample(rt, FT.own_outputs(model, X, C), E))
    assert float(after) < float(loss.detach())
    run = str(tmp_path / "ft")
    FT.main(["--run-dir", run, "--weights", tiny_weights_path, "--limit-seqs", "14", "--own-batch", "2",
             "--eval-every", "5", "--max-iterations", "1", "--foot-weight", "0.01"])
    assert np.isfinite(rows(run)[0]["own_pfc"]) and rows(run)[0]["own_pfc"] >= 0
    out_path = str(tmp_path / "ft.npz")
    FT.main(["--run-dir", run, "--weights", tiny_weights_path, "--export", out_path])
    assert synth.Model(out_path).meta["training"]["finetune_control"]["foot_weight"] == 0.01
    run2 = str(tmp_path / "ft2")                      # random takes only, the term on controlled ones only
    FT.main(["--run-dir", run2, "--weights", tiny_weights_path, "--limit-seqs", "14", "--own-batch", "2",
             "--eval-every", "5", "--max-iterations", "1", "--foot-weight", "0.01", "--foot-takes", "controlled",
             "--random-share", "1.0"])
    assert "own_pfc" not in rows(run2)[0] and not rows(run2)[0]["control"]
