"""numpy TC-LSTM (core/tclstm.py) vs torch (training/model.py), and streaming vs full sequence."""
import os

import numpy as np
import pytest

from dance_synth_addon.core import tclstm, weights as W

torch = pytest.importorskip("torch", reason="torch is needed for the numpy/torch parity test")
from training.config import Config  # noqa: E402
from training.model import TCLSTM as TorchTCLSTM, from_weights as torch_model  # noqa: E402

T = 300
TOL = 5e-5   # float32 through 10 residual blocks and 2 LSTM layers over 300 frames (seen: ~3e-6)


def check(tensors, meta):
    net = tclstm.TCLSTM(tensors, meta["config"])
    tm = torch_model(tensors, meta)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, T, net.D)).astype(np.float32)
    c = rng.normal(size=(2, T, net.cond_dim)).astype(np.float32)
    with torch.no_grad():
        mu_t, ls_t, lg_t, _ = tm(torch.from_numpy(x), torch.from_numpy(c))
    mu, ls, lg = net.forward_sequence(x, c)
    errs = [np.abs(a.numpy() - b).max() for a, b in ((mu_t, mu), (ls_t, ls), (lg_t, lg))]
    print(f"numpy vs torch, {T} teacher-forced frames: max |diff| mu {errs[0]:.2e}, "
          f"log_sigma {errs[1]:.2e}, contact logits {errs[2]:.2e}")
    assert max(errs) < TOL
    state = net.init_state(2)
    cts = net.cond_terms(c)
    outs = [net.step(state, x[:, t], cts[:, t]) for t in range(T)]
    smu = np.stack([o[0] for o in outs], 1)
    slg = np.stack([o[2] for o in outs], 1)
    print(f"streaming vs full: max |diff| {np.abs(smu - mu).max():.2e}")
    assert np.abs(smu - mu).max() < 1e-4 and np.abs(slg - lg).max() < 1e-4


def test_parity_random_weights(tiny_weights_path):
    check(*W.load(tiny_weights_path))


def test_parity_random_weights_paper_sized(tmp_path):
    """The paper's widths (128 channels, 512 code, 10 blocks) with random Xavier weights."""
    from dance_synth_addon.core.features import layout
    from dance_synth_addon.core.skeleton import Skeleton
    cfg = Config(lstm_hidden=64)
    skel = Skeleton.default()
    D = layout(len(skel.names))["size"]
    torch.manual_seed(0)
    tm = TorchTCLSTM(cfg, D, 3)
    tensors = {k: v.detach().numpy() for k, v in tm.state_dict().items()}
    meta = {"config": cfg.to_dict(), "norm_mean": [0.0] * D, "styles": ["a", "b", "c"]}
    check(tensors, meta)


def test_parity_deferred_and_plain_past_taps(tmp_path):
    """Streaming defers a block's past-tap products when its dilation (>= 2) divides the longest
    one (here 2 and 4 of 4) and multiplies every frame otherwise (1 and 3): both paths, 2 takes."""
    from dance_synth_addon.core.features import layout
    from dance_synth_addon.core.skeleton import Skeleton
    cfg = Config(channels=16, code=24, lstm_hidden=16, dilations=(1, 3, 2, 4, 3, 2))
    D = layout(len(Skeleton.default().names))["size"]
    torch.manual_seed(1)
    tm = TorchTCLSTM(cfg, D, 2)
    tensors = {k: v.detach().numpy() for k, v in tm.state_dict().items()}
    meta = {"config": cfg.to_dict(), "norm_mean": [0.0] * D, "styles": ["a", "b"]}
    net = tclstm.TCLSTM(tensors, meta["config"])
    assert [w is not None for w in net.w_past] == [False, False, True, True, False, True]
    check(tensors, meta)


def test_parity_bundled_weights():
    if not os.path.exists(W.DEFAULT_PATH):
        pytest.skip("no bundled weights file")
    check(*W.load(W.DEFAULT_PATH))
