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
            "--eval-every", "2", "--max-iterations", "2"]
    FT.main(args)
    r = rows(run)
    assert [x["iteration"] for x in r] == [1, 2]
    for x in r:
        # the sampled frames rebuilt in torch (mean + spread x the same draws) are the numpy take's
        assert x["torch_numpy_gap"] < 1e-3, x
        assert np.isfinite(x["melody"]) and x["melody"] >= 0 and np.isfinite(x["nll"])
    assert np.isfinite(r[-1]["quick_r"]) and np.isfinite(r[-1]["val_nll"])
    FT.main(args)                                   # resumes from last.pt
    r = rows(run)
    assert [x["iteration"] for x in r][-2:] == [3, 4]
    assert all(x["torch_numpy_gap"] < 1e-3 and np.isfinite(x["melody"]) for x in r[-2:])
    out = str(tmp_path / "ft.npz")
    FT.main(["--run-dir", run, "--weights", tiny_weights_path, "--export", out])
    m = synth.Model(out)
    ft = m.meta["training"]["finetune_control"]
    assert ft["iterations"] == 4 and ft["own_batch"] == 2 and ft["lr"] == 3e-5   # the run's settings
    assert ft["melody_weight"] == 1.0 and ft["control_gain"] == 4.0
    assert synth.generate("salsa", 1.0, model=m)[0].frames == 30


def test_defaults_are_the_shipped_recipe():
    from training import finetune_control as FT
    import argparse
    seen = {}

    class Stop(Exception):
        pass

    def grab(self, argv=None):
        ns = orig(self, argv)
        seen.update(vars(ns))
        raise Stop
    orig = argparse.ArgumentParser.parse_args
    argparse.ArgumentParser.parse_args = grab
    try:
        with pytest.raises(Stop):
            FT.main([])
    finally:
        argparse.ArgumentParser.parse_args = orig
    assert (seen["lr"], seen["melody_weight"], seen["max_iterations"]) == (3e-5, 1.0, 249)
    assert (seen["control_gain"], seen["control_integral"]) == (FT.RECIPE_GAIN, FT.RECIPE_INTEGRAL)


def test_finetune_with_the_kinetic_term_logs_it_finite(tiny_weights_path, tmp_path):
    """The salsa stage's terms (kinetic, random own takes) run end to end: the reference from the
    weights' skeleton, the term finite, random takes free of the melody loss."""
    from training import finetune_control as FT
    run = str(tmp_path / "kin")
    FT.main(["--run-dir", run, "--weights", tiny_weights_path, "--limit-seqs", "14", "--own-batch", "2",
             "--eval-every", "100", "--max-iterations", "4", "--kinetic-weight", "1", "--random-share", "0.5"])
    r = rows(run)
    assert len(r) == 4 and all(np.isfinite(x["kinetic"]) and x["kinetic"] >= 0 for x in r)
    assert all(x["melody"] == 0.0 for x in r if x["random"]) and all(x["torch_numpy_gap"] < 1e-3 for x in r)
