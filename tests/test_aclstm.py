"""training/aclstm.py, the acLSTM baseline: auto-conditioned loss trains, synthesis is deterministic."""
import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the baseline trains with torch")
from training import aclstm  # noqa: E402


def test_rollout_loss_trains_and_feeds_back_its_own_output():
    cfg = aclstm.ACConfig(hidden=16, layers=2, seq_len=30, seed_frames=10)
    torch.manual_seed(0)
    model = aclstm.ACLSTM(cfg, 12, 3)
    t = torch.linspace(0, 6, 31)
    x = torch.stack([torch.sin(t * (k + 1)) for k in range(10)] + [torch.zeros(31), torch.ones(31)], -1)[None].repeat(4, 1, 1)
    style = torch.eye(3)[[0, 1, 2, 0]]
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    first = None
    for _ in range(25):
        loss, mse, _ = aclstm.rollout_loss(model, x, style, cfg)
        first = first if first is not None else mse
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert np.isfinite(mse) and mse < 0.8 * first
    # the self-fed blocks matter: the loss changes when the ground-truth blocks get longer
    longer = aclstm.ACConfig(**{**cfg.to_dict(), "gt_len": 30, "cond_len": 1})
    with torch.no_grad():
        assert aclstm.rollout_loss(model, x, style, longer)[1] != aclstm.rollout_loss(model, x, style, cfg)[1]


def test_synthesis_is_deterministic_per_seed():
    cfg = aclstm.ACConfig(hidden=16, layers=2)
    torch.manual_seed(1)
    model = aclstm.ACLSTM(cfg, 12, 3)
    seed = np.random.default_rng(0).normal(size=(2, 10, 12))
    a = aclstm.synthesize(model, seed, 1, 30, 3)
    b = aclstm.synthesize(model, seed, 1, 30, 3)
    assert a.shape == (2, 30, 12) and np.array_equal(a, b)
    assert np.array_equal(a[:, :10], seed.astype(np.float32))
    assert set(np.unique(a[:, 10:, -2:])) <= {0.0, 1.0}      # contacts thresholded when fed back
