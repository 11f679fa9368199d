"""TC-LSTM in torch (paper, section 4): temporal-convolution encoder with control signals, LSTM
decoder to a diagonal Gaussian over the next feature frame plus foot-contact logits.

Shapes: B batch, T time, D feature size (continuous Dc = D - 2 plus 2 contacts),
K = control size (12 melody points + 1 "control on" flag + S style one-hot).
The numpy twin is dance_synth_addon/core/tclstm.py; tests/test_parity.py keeps them equal.
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

from dance_synth_addon.core.weights import control_size


class CausalConv(nn.Conv1d):
    """Conv1d that only sees the past: left padding (kernel - 1) * dilation."""

    def __init__(self, cin, cout, kernel, dilation=1):
        super().__init__(cin, cout, kernel, dilation=dilation)
        self.left = (kernel - 1) * dilation

    def forward(self, x):                      # x (B, C, T)
        return super().forward(F.pad(x, (self.left, 0)))


def gate(z):
    """The gated unit: tanh of the first half of the channels x sigmoid of the second."""
    a, b = z.chunk(2, dim=1)
    return torch.tanh(a) * torch.sigmoid(b)


class ResidualControlBlock(nn.Module):
    """Dilated causal conv of the motion code + 1x1 conv of the controls, summed, gated;
    residual and skip outputs through 1x1 convs."""

    def __init__(self, ch, cond, code, kernel, dilation):
        super().__init__()
        self.dil = CausalConv(ch, 2 * ch, kernel, dilation)
        self.cond = nn.Conv1d(cond, 2 * ch, 1)
        self.res = nn.Conv1d(ch, ch, 1)
        self.skip = nn.Conv1d(ch, code, 1)

    def forward(self, h, c):                    # h (B, ch, T), c (B, cond, T)
        g = gate(self.dil(h) + self.cond(c))
        return h + self.res(g), self.skip(g)


class TCLSTM(nn.Module):
    def __init__(self, cfg, feat_dim, n_styles):
        super().__init__()
        self.cfg = cfg
        self.feat_dim = feat_dim
        self.cont_dim = feat_dim - 2
        self.cond_dim = control_size(cfg.control_points, n_styles, cfg.beat_phase)
        ch = cfg.channels
        self.in1 = CausalConv(feat_dim, ch, cfg.input_kernel)
        self.in2 = CausalConv(ch, ch, cfg.input_kernel)
        self.blocks = nn.ModuleList(ResidualControlBlock(ch, self.cond_dim, cfg.code, cfg.res_kernel, d)
                                    for d in cfg.dilations)
        self.lstm = nn.LSTM(cfg.code, cfg.lstm_hidden, num_layers=cfg.lstm_layers, batch_first=True)
        self.head = nn.Linear(cfg.lstm_hidden, 2 * self.cont_dim + 2)
        for m in self.modules():
            if isinstance(m, (nn.Conv1d, nn.Linear)):
                nn.init.xavier_normal_(m.weight)
                nn.init.zeros_(m.bias)
        for name, p in self.lstm.named_parameters():
            if "weight" in name:
                nn.init.xavier_normal_(p)
            else:
                nn.init.zeros_(p)

    def encode(self, x, c):
        """x (B, T, D) past frames (frame t-1 at step t), c (B, T, K) -> m (B, T, code)."""
        h = F.relu(self.in1(x.transpose(1, 2)))
        h = F.relu(self.in2(h))
        ct = c.transpose(1, 2)
        skips = 0
        for blk in self.blocks:
            h, s = blk(h, ct)
            skips = skips + s
        return F.relu(skips).transpose(1, 2)

    def forward(self, x, c, state=None):
        """-> mu (B, T, Dc), log_sigma (B, T, Dc), contact logits (B, T, 2), lstm state."""
        m = self.encode(x, c)
        y, state = self.lstm(m, state)
        out = self.head(y)
        Dc = self.cont_dim
        mu = out[..., :Dc]
        log_sigma = out[..., Dc:2 * Dc].clamp(self.cfg.log_sigma_min, self.cfg.log_sigma_max)
        return mu, log_sigma, out[..., 2 * Dc:], state


def losses(mu, log_sigma, logits, target, mask, cfg):
    """NLL + smooth * second difference of mu + contact BCE, each averaged over masked frames.

    target (B, T, D) normalised frames (contacts 0/1 in the last 2), mask (B, T) 1 where scored.
    """
    Dc = mu.shape[-1]
    y = target[..., :Dc]
    nll = 0.5 * ((y - mu) / log_sigma.exp()) ** 2 + log_sigma + 0.9189385332046727
    w = mask / mask.sum().clamp_min(1.0)
    nll = (nll.mean(-1) * w).sum()
    d2 = mu[:, 2:] + mu[:, :-2] - 2 * mu[:, 1:-1]
    m2 = mask[:, 2:] * mask[:, 1:-1] * mask[:, :-2]
    smooth = ((d2 ** 2).mean(-1) * m2).sum() / m2.sum().clamp_min(1.0)
    bce = F.binary_cross_entropy_with_logits(logits, target[..., Dc:], reduction="none").mean(-1)
    bce = (bce * w).sum()
    total = nll + cfg.smooth_weight * smooth + cfg.contact_weight * bce
    return total, {"nll": float(nll.detach()), "smooth": float(smooth.detach()), "bce": float(bce.detach())}


def from_weights(tensors, meta):
    """A TCLSTM (eval mode) holding the tensors of a weights file (core/weights.py format)."""
    from training.config import Config
    cfg = Config.from_dict(meta["config"])
    m = TCLSTM(cfg, len(meta["norm_mean"]), len(meta["styles"]))
    m.load_state_dict({k: torch.from_numpy(v) for k, v in tensors.items() if k not in ("seeds", "seed_styles")})
    return m.eval()
