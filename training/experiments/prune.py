"""An experiment, not the shipped recipe (docs/experiments.md): structured pruning of a trained
weights file into a narrower TC-LSTM, as a train.py checkpoint (epoch 0).

    python training/experiments/prune.py dance_synth_addon/weights/tclstm.npz --run-dir runs/pruned   # 96 ch, code 256
    python training/experiments/prune.py dance_synth_addon/weights/tclstm.npz --run-dir runs/pr4 --channels 128 --code 256
    python training/train.py --run-dir runs/pruned        # fine-tunes it (resumes the checkpoint)

The runtime's step is bound by the weight bytes it reads (benchmarks/inference.py), so a smaller
shape is faster; starting it from the trained model's most used units keeps more of what that
model learnt than training the shape from scratch. Units are ranked on the training windows by
activation spread (standard deviation: the means are kept, below) x the norm of the weights that
read them:
- code units m_j (skip sum -> LSTM input), ranked through the LSTM's input weights;
- residual-stream channels (one set for every block, as the stream is a sum), through the dilated
  convs of all blocks; the first input layer's channels through the second;
- gated units of each block (its own set), through its residual and skip weights.
A dropped unit's mean activation moves into the bias of what read it (mean replacement). Then
(refit, the default) every linear map is refitted by least squares, in forward order, from what the
pruned model computes to what the source computes there. On the bundled weights, to 96 channels
and code 256: validation NLL -0.184 -> +1.28 with the selection alone, -0.01 refitted (training from
scratch reaches +1.29 after its first epoch).
The checkpoint keeps the source's normalisation and melody statistics, so the same data reads the same.
"""
import argparse
import dataclasses
import hashlib
import os
import sys

import numpy as np
import torch
import torch.nn.functional as F

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)
from training import config as config_mod  # noqa: E402
from training import data as data_mod  # noqa: E402
from training import train as train_mod  # noqa: E402
from training.model import TCLSTM, from_weights, gate  # noqa: E402
from dance_synth_addon.core import weights as wmod  # noqa: E402


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def activations(model, batches):
    """Mean and mean square, over all frames, of each layer's units -> dict of (mean, meansq) arrays:
    'p1' (first input layer), 'h' (list: residual stream into each block), 'g' (list: gates), 'm'."""
    acc = {}

    def add(key, a):                       # a (B, C, T)
        a = a.detach().double()
        s, s2, n = a.sum((0, 2)), (a ** 2).sum((0, 2)), a.shape[0] * a.shape[2]
        if key in acc:
            acc[key][0].add_(s)
            acc[key][1].add_(s2)
            acc[key][2] += n
        else:
            acc[key] = [s, s2, n]

    with torch.no_grad():
        for x, c in batches:
            p1 = F.relu(model.in1(x.transpose(1, 2)))
            add("p1", p1)
            h = F.relu(model.in2(p1))
            ct = c.transpose(1, 2)
            skips = 0
            for b, blk in enumerate(model.blocks):
                add(f"h{b}", h)
                g = gate(blk.dil(h) + blk.cond(ct))
                add(f"g{b}", g)
                h = h + blk.res(g)
                skips = skips + blk.skip(g)
            add("m", F.relu(skips))
    return {k: ((s / n).numpy(), (s2 / n).numpy()) for k, (s, s2, n) in acc.items()}


def _top(score, n):
    return np.sort(np.argsort(-score, kind="stable")[:n])


def _norm(w, axis):
    return np.sqrt((w.astype(np.float64) ** 2).sum(axis=axis))


def choose(t, act, nb, ch_new, code_new):
    """Indices kept: p1 (in1 outputs), r (residual stream), a[b] (gates of block b), c (code)."""
    rms = {k: np.sqrt(np.maximum(v[1] - v[0] ** 2, 0)) for k, v in act.items()}  # means are kept (below)
    p1 = _top(rms["p1"] * _norm(t["in2.weight"], (0, 2)), ch_new)
    r_score = sum(rms[f"h{b}"] * _norm(t[f"blocks.{b}.dil.weight"], (0, 2)) for b in range(nb))
    r = _top(r_score, ch_new)
    c = _top(rms["m"] * _norm(t["lstm.weight_ih_l0"], 0), code_new)
    a = []
    for b in range(nb):
        reads = np.sqrt(_norm(t[f"blocks.{b}.res.weight"][r], (0, 2)) ** 2 +
                        _norm(t[f"blocks.{b}.skip.weight"][c], (0, 2)) ** 2)
        a.append(_top(rms[f"g{b}"] * reads, ch_new))
    return p1, r, a, c


def prune_tensors(t, act, keep):
    """The student's state dict (numpy) from the teacher's tensors t and the kept indices."""
    p1, r, a, c = keep
    mean = {k: v[0] for k, v in act.items()}
    ch = t["in1.weight"].shape[0]
    nb = sum(1 for k in t if k.endswith(".dil.weight"))
    out = {k: v for k, v in t.items() if k.startswith(("lstm.", "head."))}
    drop = lambda keep_idx, n: np.setdiff1d(np.arange(n), keep_idx)  # noqa: E731
    out["in1.weight"], out["in1.bias"] = t["in1.weight"][p1], t["in1.bias"][p1]
    w2 = t["in2.weight"]
    dp = drop(p1, ch)
    out["in2.bias"] = (t["in2.bias"] + w2[:, dp].sum(2) @ mean["p1"][dp])[r]
    out["in2.weight"] = w2[r][:, p1]
    dr = drop(r, ch)
    for b in range(nb):
        p = f"blocks.{b}."
        rows = np.concatenate([a[b], ch + a[b]])
        wd = t[p + "dil.weight"]
        # a dropped stream channel keeps its mean (both taps read it, except in the first d frames)
        out[p + "dil.bias"] = (t[p + "dil.bias"] + wd[:, dr].sum(2) @ mean[f"h{b}"][dr])[rows]
        out[p + "dil.weight"] = wd[rows][:, r]
        out[p + "cond.weight"], out[p + "cond.bias"] = t[p + "cond.weight"][rows], t[p + "cond.bias"][rows]
        da = drop(a[b], ch)
        g_mean = mean[f"g{b}"][da]
        wr, ws = t[p + "res.weight"][:, :, 0], t[p + "skip.weight"][:, :, 0]
        out[p + "res.weight"] = t[p + "res.weight"][r][:, a[b]]
        out[p + "res.bias"] = (t[p + "res.bias"] + wr[:, da] @ g_mean)[r]
        out[p + "skip.weight"] = t[p + "skip.weight"][c][:, a[b]]
        out[p + "skip.bias"] = (t[p + "skip.bias"] + ws[:, da] @ g_mean)[c]
    # a dropped code unit: relu of the skip sum, its mean moves into the LSTM's input bias
    dc = drop(c, t["lstm.weight_ih_l0"].shape[1])
    out["lstm.bias_ih_l0"] = t["lstm.bias_ih_l0"] + t["lstm.weight_ih_l0"][:, dc] @ mean["m"][dc]
    out["lstm.weight_ih_l0"] = t["lstm.weight_ih_l0"][:, c]
    return {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in out.items()}


def _taps(h, k, d):
    """h (B, C, T) -> (B*T, k*C): the inputs a causal conv (kernel k, dilation d) reads at each
    frame, tap i (reading t - (k-1-i) d) in columns i*C..(i+1)*C, zero before t = 0."""
    B, C, T = h.shape
    pad = F.pad(h, ((k - 1) * d, 0))
    return torch.cat([pad[:, :, i * d:i * d + T] for i in range(k)], 1).transpose(1, 2).reshape(B * T, k * C)


def _flat(a):
    """(B, C, T) -> (B*T, C)"""
    return a.transpose(1, 2).reshape(-1, a.shape[1])


class _LeastSquares:
    """Accumulates X'X and X'Y over batches (X with a constant column) -> the affine map X -> Y."""

    def __init__(self):
        self.A = self.B = None

    def add(self, x, y):
        x = torch.cat([x.double(), torch.ones(len(x), 1, dtype=torch.float64)], 1)
        y = y.double()
        if self.A is None:
            self.A, self.B = x.T @ x, x.T @ y
        else:
            self.A += x.T @ x
            self.B += x.T @ y

    def solve(self, ridge):
        """-> (weight (in, out), bias (out,)), ridge relative to the mean input power."""
        A = self.A.numpy()
        lam = ridge * np.trace(A) / len(A)
        W = np.linalg.solve(A + lam * np.eye(len(A)), self.B.numpy())
        return W[:-1], W[-1]


def _conv_weight(w, k):
    """(k*C, out) from _LeastSquares over _taps -> torch Conv1d weight (out, C, k)."""
    C = w.shape[0] // k
    return np.ascontiguousarray(w.reshape(k, C, -1).transpose(2, 1, 0))


def refit(teacher, student_t, keep, batches, ridge=1e-4):
    """Refit the student's linear maps, in forward order, by least squares on the batches: each map
    reads what the student itself computes up to there and is fitted to what the teacher computes
    there (the residual stream is fitted to the teacher's stream, so drift does not add up; the
    LSTM input to the teacher's LSTM input pre-activation). Returns the refitted tensors."""
    idx = lambda i: torch.as_tensor(np.asarray(i))  # noqa: E731
    p1, r, a, c = idx(keep[0]), idx(keep[1]), [idx(x) for x in keep[2]], idx(keep[3])
    out = dict(student_t)
    tt = {k: torch.from_numpy(v) for k, v in student_t.items()}
    ki = teacher.in1.kernel_size[0]
    kr = teacher.blocks[0].dil.kernel_size[0]
    ch = teacher.blocks[0].res.out_channels
    rows = [torch.cat([ab, ch + ab]) for ab in a]
    with torch.no_grad():
        # per batch: teacher stream h, student stream hs, the control c; advanced one layer per stage
        st = []
        for x, cc in batches:
            p = F.relu(teacher.in1(x.transpose(1, 2)))
            pre2 = teacher.in2(p)
            st.append({"p1s": p[:, p1], "pre2": pre2[:, r], "h": F.relu(pre2), "c": cc.transpose(1, 2)})
        fit = _LeastSquares()
        for s in st:
            fit.add(_taps(s["p1s"], ki, 1), _flat(s.pop("pre2")))
        w, b = fit.solve(ridge)
        out["in2.weight"], out["in2.bias"] = _conv_weight(w, ki), b
        w2, b2 = torch.from_numpy(out["in2.weight"]).float(), torch.from_numpy(b).float()
        for s in st:
            s["hs"] = F.relu(F.conv1d(F.pad(s.pop("p1s"), (ki - 1, 0)), w2, b2))
            s["skip"], s["gs"] = 0, []
        for bi, blk in enumerate(teacher.blocks):
            p = f"blocks.{bi}."
            d = blk.dil.dilation[0]
            fit = _LeastSquares()
            for s in st:
                fit.add(_taps(s["hs"], kr, d), _flat(blk.dil(s["h"])[:, rows[bi]]))
            w, b = fit.solve(ridge)
            out[p + "dil.weight"], out[p + "dil.bias"] = _conv_weight(w, kr), b
            wd, bd = torch.from_numpy(out[p + "dil.weight"]).float(), torch.from_numpy(b).float()
            fit = _LeastSquares()
            for s in st:
                gs = gate(F.conv1d(F.pad(s["hs"], ((kr - 1) * d, 0)), wd, bd, dilation=d) +
                          F.conv1d(s["c"], tt[p + "cond.weight"], tt[p + "cond.bias"]))
                s["h"], skip = blk(s["h"], s["c"])
                s["skip"] = s["skip"] + skip
                s["gs"].append(gs)
                fit.add(_flat(gs), _flat(s["h"][:, r] - s["hs"]))
            w, b = fit.solve(ridge)
            out[p + "res.weight"], out[p + "res.bias"] = np.ascontiguousarray(w.T[:, :, None]), b
            wr, br = torch.from_numpy(out[p + "res.weight"]).float(), torch.from_numpy(b).float()
            for s in st:
                s["hs"] = s["hs"] + F.conv1d(s["gs"][-1], wr, br)
        # the skip sum of all blocks at once, to the teacher's (before its ReLU)
        nb = len(teacher.blocks)
        fit = _LeastSquares()
        for s in st:
            fit.add(_flat(torch.cat(s["gs"], 1)), _flat(s["skip"][:, c]))
        w, b = fit.solve(ridge)
        n = len(a[0])
        for bi in range(nb):
            out[f"blocks.{bi}.skip.weight"] = np.ascontiguousarray(w[bi * n:(bi + 1) * n].T[:, :, None])
            out[f"blocks.{bi}.skip.bias"] = b / nb
        # the LSTM's input map, to the teacher's input pre-activation
        wih, bih = teacher.lstm.weight_ih_l0, teacher.lstm.bias_ih_l0
        fit = _LeastSquares()
        for s in st:
            ms = F.relu(F.conv1d(torch.cat(s["gs"], 1), torch.from_numpy(w.T[:, :, None].copy()).float(),
                                 torch.from_numpy(b).float()))
            fit.add(_flat(ms), _flat(F.relu(s["skip"])) @ wih.T + bih)     # the teacher's m = relu(skip sum)
        w, b = fit.solve(ridge)
        out["lstm.weight_ih_l0"], out["lstm.bias_ih_l0"] = np.ascontiguousarray(w.T), b
    return {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in out.items()}


def windows(seqs, cfg, rng, n_batches):
    """Training batches as train.py draws them (control on with p, noise on), without dropout."""
    train = [d for d in seqs if not d["valid"]]
    wins = train_mod.make_windows(train, cfg.seq_len, rng)
    wins = [wins[i] for i in rng.permutation(len(wins))][:n_batches * cfg.batch]
    for k in range(0, len(wins), cfg.batch):
        x, c, _, _ = train_mod.batch_from(train, wins[k:k + cfg.batch], cfg, rng)
        yield x, c


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("weights", help="the trained weights file to prune")
    narrow = dataclasses.replace(config_mod.get("cpu"), code=256, channels=96)   # 65 % of the weight bytes
    ap.add_argument("--channels", type=int, default=narrow.channels, help="residual and gate width to keep")
    ap.add_argument("--code", type=int, default=narrow.code, help="code units (LSTM input) to keep")
    ap.add_argument("--run-dir", required=True)
    ap.add_argument("--epochs", type=int, default=40, help="epochs of the fine-tune train.py will run")
    ap.add_argument("--lr", type=float, default=1e-4, help="its learning rate (/10 at lr_drop_at)")
    ap.add_argument("--distill-weight", type=float, default=1.0,
                    help="weight of KL(source || student) in the fine-tune's loss (0: data only)")
    ap.add_argument("--batches", type=int, default=12, help="training batches the ranking and refit are measured on")
    ap.add_argument("--no-refit", dest="refit", action="store_false",
                    help="keep the selected weights (means in the biases) instead of refitting each map")
    ap.add_argument("--data-dir", default=data_mod.DATA_DIR)
    ap.add_argument("--limit-seqs", type=int, default=0, help="use only the first N sequences (tests)")
    a = ap.parse_args(argv)

    tensors, meta = wmod.load(a.weights)
    teacher = from_weights(tensors, meta)
    src_cfg = teacher.cfg
    if not (0 < a.channels <= src_cfg.channels and 0 < a.code <= src_cfg.code):
        raise SystemExit(f"{a.weights} has {src_cfg.channels} channels and code {src_cfg.code}: cannot keep "
                         f"{a.channels} and {a.code}")
    cfg = dataclasses.replace(src_cfg, preset=src_cfg.preset + "-pruned", channels=a.channels, code=a.code,
                              epochs=a.epochs, lr=a.lr,
                              notes={**src_cfg.notes, "pruned_from": os.path.basename(a.weights),
                                     "pruned_from_sha256": _sha256(a.weights)})
    skel, seqs, summary = data_mod.load_dataset(cfg.fps, a.data_dir, log=lambda *_: None)
    if a.limit_seqs:
        seqs = [d for d in seqs if not d["valid"]][:a.limit_seqs] + [d for d in seqs if d["valid"]][:2]
    stats = train_mod.stats_of_weights(meta)
    train_mod.prepare(seqs, cfg, stats)
    rng = np.random.default_rng(cfg.seed)
    t = {k: v for k, v in tensors.items() if k not in ("seeds", "seed_styles")}
    batches = list(windows(seqs, src_cfg, rng, a.batches))
    act = activations(teacher, batches)
    keep = choose(t, act, len(cfg.dilations), cfg.channels, cfg.code)
    pruned = prune_tensors(t, act, keep)
    if a.refit:
        pruned = refit(teacher, pruned, keep, batches)
    student = TCLSTM(cfg, teacher.feat_dim, len(cfg.styles))
    student.load_state_dict({k: torch.from_numpy(v) for k, v in pruned.items()})
    val_src = train_mod.evaluate(teacher, seqs, cfg, np.random.default_rng(0))
    val_new = train_mod.evaluate(student, seqs, cfg, np.random.default_rng(0))
    n_src = sum(p.numel() for p in teacher.parameters())
    n_new = sum(p.numel() for p in student.parameters())
    print(f"{a.weights}: {n_src / 1e6:.2f} M parameters, validation NLL {val_src:+.4f}; pruned to "
          f"{cfg.channels} channels, code {cfg.code}{' and refitted' if a.refit else ''}: {n_new / 1e6:.2f} M, "
          f"validation NLL {val_new:+.4f}")
    os.makedirs(a.run_dir, exist_ok=True)
    opt = torch.optim.RMSprop(student.parameters(), lr=cfg.lr)
    state = {"config": cfg.to_dict(), "model": student.state_dict(), "optimizer": opt.state_dict(),
             "epoch": 0, "history": [], "stats": stats, "skeleton": meta["skeleton"],
             "feature_dim": teacher.feat_dim, "data_summary": meta["data_summary"], "wall_seconds": 0.0,
             "pruned": {"source": a.weights, "refit": a.refit, "source_val_nll": val_src, "val_nll": val_new,
                        "teacher": os.path.relpath(os.path.abspath(a.weights), ROOT) if a.distill_weight > 0 else "",
                        "distill_weight": a.distill_weight}}
    path = os.path.join(a.run_dir, "last.pt")
    if os.path.exists(path):
        raise SystemExit(f"{path} exists: pruning would overwrite a run")
    torch.save(state, path)
    print(f"wrote {path}: fine-tune it with training/experiments/prune.py --train {a.run_dir}")
    return val_src, val_new


def distill_kl(mu, log_sigma, t_mu, t_log_sigma, mask):
    """KL(teacher || model) of the two diagonal Gaussians, per dimension, averaged over masked frames:
    the expected NLL of the teacher's samples less its entropy (so data NLL and this add alike)."""
    kl = (log_sigma - t_log_sigma + 0.5 * (torch.exp(2 * (t_log_sigma - log_sigma))
                                           + ((t_mu - mu) / log_sigma.exp()) ** 2) - 0.5)
    w = mask / mask.sum().clamp_min(1.0)
    return (kl.mean(-1) * w).sum()


def load_teacher(path, norm_mean, norm_std):
    """The frozen model of weights file `path`, to distil from; it must read frames normalised as the
    student's (same statistics), or its predictions mean something else."""
    import numpy as np
    from dance_synth_addon.core import weights as wmod
    tensors, meta = wmod.load(path)
    if not (np.allclose(meta["norm_mean"], norm_mean) and np.allclose(meta["norm_std"], norm_std)):
        raise SystemExit(f"teacher {path} was trained on other normalisation statistics")
    teacher = from_weights(tensors, meta)
    for p in teacher.parameters():
        p.requires_grad_(False)
    return teacher


def distillation(resume, stats, log):
    """train.main's extra_loss: KL(source || student) from the checkpoint's "pruned" record; the
    source reads the frames without input dropout, as at run time."""
    rec = (resume or {}).get("pruned", {})
    if not rec.get("teacher") or not rec.get("distill_weight"):
        return None
    teacher = load_teacher(os.path.join(ROOT, rec["teacher"]), stats["mean"], stats["std"])
    w = float(rec["distill_weight"])
    log(f"distilling from {rec['teacher']} (weight {w})")

    def term(x_clean, c, mu, ls, mask):
        with torch.no_grad():
            t_mu, t_ls, _, _ = teacher(x_clean, c)
        kl = distill_kl(mu, ls, t_mu, t_ls, mask)
        return w * kl, float(kl.detach()), "kl"
    return term


def train_pruned(run_dir, data_dir=data_mod.DATA_DIR, limit_seqs=0):
    """Fine-tune a pruned checkpoint with train.py and the distillation term (resumable)."""
    argv = ["--run-dir", run_dir, "--data-dir", data_dir] + (["--limit-seqs", str(limit_seqs)] if limit_seqs else [])
    return train_mod.main(argv, extra_loss=distillation)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--train":
        train_pruned(sys.argv[2])
    else:
        main()
