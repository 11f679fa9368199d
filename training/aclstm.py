"""acLSTM baseline (Li et al. 2017, "Auto-Conditioned Recurrent Networks for Extended Complex Human
Motion Synthesis"), trained on the same frames as TC-LSTM, for training/evaluate.py.

The method: a 3-layer LSTM that predicts the next frame deterministically (MSE), trained with
auto-conditioning: within each window, blocks of `gt_len` ground-truth input frames alternate with
blocks of `cond_len` frames where the network's own previous output is fed back, so it learns to
recover from its own errors. Differences from the paper, stated: it predicts our feature frames
(training/data.py, normalised; contacts through a BCE head) instead of joint positions, it gets the
style one-hot like TC-LSTM (one model for all styles), and it is narrower (256 units, not 1024) so
it trains on 2 CPU cores in about as long as TC-LSTM's cpu preset per epoch.

    python training/aclstm.py --run-dir runs/aclstm [--max-minutes 40]     # resumes from last.pt
"""
import argparse
import csv
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from training import data as data_mod  # noqa: E402
from training import train as tc_train  # noqa: E402
from training.config import Config  # noqa: E402


@dataclass
class ACConfig:
    hidden: int = 256
    layers: int = 3
    seq_len: int = 120           # 30 warm-up frames + 90 auto-conditioned
    seed_frames: int = 30
    gt_len: int = 5              # paper: 5 ground-truth frames, then 5 self-fed frames
    cond_len: int = 5
    batch: int = 32
    epochs: int = 60
    lr: float = 1e-3
    lr_drop_at: float = 0.7
    contact_weight: float = 0.1
    grad_clip: float = 1.0
    max_minutes: float = 0.0
    seed: int = 0
    fps: float = 30.0
    styles: tuple = Config().styles

    def to_dict(self):
        return dataclasses.asdict(self)


class ACLSTM(nn.Module):
    """x (B, T, D) normalised frames + style one-hot -> next continuous frame (B, T, Dc), contact logits."""

    def __init__(self, cfg, feat_dim, n_styles):
        super().__init__()
        self.cfg, self.D, self.Dc = cfg, feat_dim, feat_dim - 2
        self.lstm = nn.LSTM(feat_dim + n_styles, cfg.hidden, num_layers=cfg.layers, batch_first=True)
        self.head = nn.Linear(cfg.hidden, self.Dc + 2)

    def step(self, x, style, state=None):       # x (B, T, D), style (B, S)
        s = style[:, None].expand(-1, x.shape[1], -1)
        y, state = self.lstm(torch.cat([x, s], dim=-1), state)
        out = self.head(y)
        return out[..., :self.Dc], out[..., self.Dc:], state

    @staticmethod
    def as_input(mu, logits):
        """Own output -> the next input frame (contacts thresholded, as at synthesis time)."""
        return torch.cat([mu, (logits > 0).float()], dim=-1)


def rollout_loss(model, x, style, cfg):
    """Auto-conditioned training on windows x (B, L+1, D): warm up on seed frames, then alternate
    gt_len ground-truth inputs and cond_len self-fed inputs; MSE + contact BCE on every predicted frame."""
    S, L = cfg.seed_frames, x.shape[1] - 1
    mu, lg, state = model.step(x[:, :S], style)
    mus, lgs = [mu], [lg]
    prev = model.as_input(mu[:, -1], lg[:, -1])
    t, k = S, 0
    while t < L:
        if k % (cfg.gt_len + cfg.cond_len) < cfg.gt_len:
            n = min(cfg.gt_len, L - t)
            mu, lg, state = model.step(x[:, t:t + n], style, state)
            k += n
        else:
            n = 1
            mu, lg, state = model.step(prev[:, None], style, state)
            k += 1
        mus.append(mu)
        lgs.append(lg)
        prev = model.as_input(mu[:, -1], lg[:, -1])
        t += n
    mu, lg = torch.cat(mus, 1), torch.cat(lgs, 1)                 # predictions of frames 1..L
    y = x[:, 1:L + 1]
    Dc = model.Dc
    mse = F.mse_loss(mu[:, S - 1:], y[:, S - 1:, :Dc])
    bce = F.binary_cross_entropy_with_logits(lg[:, S - 1:], y[:, S - 1:, Dc:])
    return mse + cfg.contact_weight * bce, float(mse.detach()), float(bce.detach())


@torch.no_grad()
def synthesize(model, seed_x, style_id, n_frames, n_styles):
    """seed_x (B, S, D) normalised seed frames -> (B, n_frames, D) normalised frames (seed included).
    Deterministic, as in the paper: the same seed frames give the same dance."""
    model.eval()
    B, S, D = seed_x.shape
    style = torch.zeros(B, n_styles)
    style[:, style_id] = 1.0
    x = torch.as_tensor(seed_x, dtype=torch.float32)
    out = torch.zeros(B, n_frames, D)
    out[:, :S] = x
    mu, lg, state = model.step(x, style)
    prev = model.as_input(mu[:, -1], lg[:, -1])
    for t in range(S, n_frames):
        out[:, t] = prev
        mu, lg, state = model.step(prev[:, None], style, state)
        prev = model.as_input(mu[:, -1], lg[:, -1])
    return out.numpy()


def load(path):
    ck = torch.load(path, map_location="cpu", weights_only=False)
    cfg = ACConfig(**{k: (tuple(v) if k == "styles" else v) for k, v in ck["config"].items()})
    model = ACLSTM(cfg, ck["feature_dim"], len(cfg.styles))
    model.load_state_dict(ck["model"])
    return model, cfg, ck


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run-dir", default="runs/aclstm")
    ap.add_argument("--epochs", type=int)
    ap.add_argument("--max-minutes", type=float)
    ap.add_argument("--limit-seqs", type=int, default=0)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--data-dir", default=data_mod.DATA_DIR)
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    os.makedirs(a.run_dir, exist_ok=True)
    ckpt = os.path.join(a.run_dir, "last.pt")
    logf = open(os.path.join(a.run_dir, "train.log"), "a")

    def log(msg):
        print(msg, flush=True)
        logf.write(msg + "\n")
        logf.flush()

    resume = torch.load(ckpt, map_location="cpu", weights_only=False) if os.path.exists(ckpt) else None
    cfg = ACConfig(**{k: (tuple(v) if k == "styles" else v) for k, v in resume["config"].items()}) if resume else ACConfig()
    if a.epochs:
        cfg = dataclasses.replace(cfg, epochs=a.epochs)
    if a.max_minutes is not None:
        cfg = dataclasses.replace(cfg, max_minutes=a.max_minutes)
    torch.manual_seed(cfg.seed)
    _, seqs, _ = data_mod.load_dataset(cfg.fps, a.data_dir, log=log)
    if a.limit_seqs:
        seqs = [d for d in seqs if not d["valid"]][:a.limit_seqs] + [d for d in seqs if d["valid"]][:2]
    tc_cfg = dataclasses.replace(Config(), fps=cfg.fps, styles=cfg.styles)
    stats = tc_train.prepare(seqs, tc_cfg, resume["stats"] if resume else None)
    train = [d for d in seqs if not d["valid"]]
    D = train[0]["x"].shape[1]
    model = ACLSTM(cfg, D, len(cfg.styles))
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    history, start = tc_train.restore(resume, model, opt)
    log(f"acLSTM {sum(p.numel() for p in model.parameters()) / 1e6:.2f} M parameters, {len(train)} training sequences")
    t0, before = time.time(), (resume or {}).get("wall_seconds", 0.0)
    L = cfg.seq_len
    for epoch in range(start, cfg.epochs):
        lr = cfg.lr * (0.1 if epoch >= int(cfg.lr_drop_at * cfg.epochs) else 1.0)
        for g in opt.param_groups:
            g["lr"] = lr
        rng = np.random.default_rng(cfg.seed + epoch)
        wins = tc_train.make_windows(train, L, rng)
        wins = [wins[i] for i in rng.permutation(len(wins))]
        nb = max(1, math.ceil(len(wins) / cfg.batch))
        tot = {"mse": 0.0, "bce": 0.0}
        model.train()
        for k in range(nb):
            x, y, style = _batch(train, wins[k * cfg.batch:(k + 1) * cfg.batch], L, len(cfg.styles))
            loss, mse, bce = rollout_loss(model, x, style, cfg)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            tot["mse"] += mse / nb
            tot["bce"] += bce / nb
        val = _val_mse(model, seqs, cfg)
        wall = before + time.time() - t0
        history.append({"epoch": epoch + 1, "lr": lr, "train_mse": tot["mse"], "train_bce": tot["bce"],
                        "val_mse": val, "wall_min": wall / 60})
        log(f"epoch {epoch + 1:3d}/{cfg.epochs}  lr {lr:.1e}  train mse {tot['mse']:.4f}  bce {tot['bce']:.4f}  "
            f"val mse {val:.4f}  {wall / 60:.1f} min")
        state = {"config": cfg.to_dict(), "model": model.state_dict(), "optimizer": opt.state_dict(),
                 "epoch": epoch + 1, "history": history, "stats": stats, "feature_dim": D, "wall_seconds": wall}
        torch.save(state, ckpt + ".tmp")
        os.replace(ckpt + ".tmp", ckpt)
        with open(os.path.join(a.run_dir, "loss.csv"), "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(history[0]))
            w.writeheader()
            w.writerows(history)
        if cfg.max_minutes and wall / 60 > cfg.max_minutes and epoch + 1 < cfg.epochs:
            log(f"stopping after {wall / 60:.1f} min (max_minutes); resume to continue")
            break
    log(json.dumps({"done": len(history) >= cfg.epochs, "epochs": len(history)}))


def _batch(seqs, wins, L, n_styles):
    B, D = len(wins), seqs[0]["x"].shape[1]
    x = np.zeros((B, L + 1, D), np.float32)
    style = np.zeros((B, n_styles), np.float32)
    for b, (i, s) in enumerate(wins):
        seg = seqs[i]["x"][s:s + L + 1]
        x[b, :len(seg)] = seg
        x[b, len(seg):] = seg[-1]
        style[b, seqs[i]["style_id"]] = 1.0
    return torch.from_numpy(x), None, torch.from_numpy(style)


@torch.no_grad()
def _val_mse(model, seqs, cfg):
    """Auto-conditioned validation loss (same schedule as training), no gradient."""
    val = [d for d in seqs if d["valid"]]
    if not val:
        return float("nan")
    wins = tc_train.make_windows(val, cfg.seq_len, np.random.default_rng(0), random_offset=False)
    model.eval()
    out = []
    for k in range(0, len(wins), 64):
        x, _, style = _batch(val, wins[k:k + 64], cfg.seq_len, len(cfg.styles))
        out.append(rollout_loss(model, x, style, cfg)[1])
    model.train()
    return float(np.mean(out))


if __name__ == "__main__":
    main()
