"""Train TC-LSTM on the prepared mocap (training/data.py), resumable, CPU or DDP (gloo).

    python training/train.py --preset cpu --run-dir runs/cpu            # resumes if runs/cpu/last.pt exists
    torchrun --nproc_per_node=2 training/train.py --preset tiny --run-dir runs/ddp

Writes <run>/last.pt (config, model, optimizer, normalisation, history), <run>/loss.csv and
<run>/loss.png, and logs progress to <run>/train.log.
"""
import argparse
import csv
import gc
import json
import math
import os
import sys
import time

import numpy as np
import torch
import torch.distributed as dist

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from training import config as config_mod  # noqa: E402
from training import data as data_mod  # noqa: E402
from training.model import TCLSTM, losses  # noqa: E402
from training.evaluate import decode_fk  # noqa: E402
from dance_synth_addon.core import beatsync, melody  # noqa: E402


def prepare(seqs, cfg, stats=None):
    """Add normalised features and control to every sequence; compute stats on the training split."""
    if stats is None:
        train = [d for d in seqs if not d["valid"]]
        X = np.concatenate([d["features"] for d in train]).astype(np.float64)
        mean, std = X.mean(0), X.std(0)
        mean[-2:], std[-2:] = 0.0, 1.0                  # contacts stay 0/1
        std = np.maximum(std, 1e-2)                      # constant dims (e.g. the root's own position)
        ctrl = np.concatenate([melody.control_signal(d["melody"], cfg.fps) for d in train])
        stats = {"mean": mean.tolist(), "std": std.tolist(), "control_scale": float(ctrl.std()),
                 "melody": data_mod.melody_stats(seqs, cfg.styles)}
    mean, std = np.asarray(stats["mean"]), np.asarray(stats["std"])
    for d in seqs:
        d["x"] = ((d["features"] - mean) / std).astype(np.float32)
        d["ctrl"] = (melody.control_signal(d["melody"], cfg.fps) / stats["control_scale"]).astype(np.float32)
        d["style_id"] = cfg.styles.index(d["style"])
    return stats


def add_beat_phase(seqs, skel, fps):
    """d["phase"] (T, 2): the beat phase of each dance from its own motion beats (the local minima
    of its joint speed, core.beatsync.motion_beats), the input the model learns to step on."""
    for d in seqs:
        pos = decode_fk(skel, d["features"])[0]
        d["phase"] = beatsync.phase_channels(beatsync.motion_beats(pos, fps), len(d["features"]), fps)


def stats_of_weights(meta):
    """The statistics (prepare's dict) a weights file was trained with, from its meta."""
    return {"mean": meta["norm_mean"], "std": meta["norm_std"], "control_scale": meta["control_scale"],
            "melody": meta["melody_stats"]}


def restore(resume, model, opt):
    """Load a checkpoint dict (or None) into model and optimizer -> (history, epochs done). A
    checkpoint with fewer control inputs than the model (the beat phase added) gets zero weights
    for the new inputs, and zero optimizer state for them, so the run goes on where it was."""
    if not resume:
        return [], 0
    state, own = dict(resume["model"]), model.state_dict()

    def grow(v, k):         # zero columns for the inputs the checkpoint lacks
        return torch.cat([v, torch.zeros(v.shape[0], own[k].shape[1] - v.shape[1], *v.shape[2:])], 1)

    grown = {k for k, v in state.items() if k.endswith("cond.weight") and v.shape[1] < own[k].shape[1]}
    for k in grown:
        state[k] = grow(state[k], k)
    model.load_state_dict(state)
    ostate = resume["optimizer"]
    if grown:
        names = list(own)
        ostate = {"param_groups": ostate["param_groups"], "state": dict(ostate["state"])}
        for i, st in ostate["state"].items():
            if names[i] in grown:
                ostate["state"][i] = {key: grow(v, names[i]) if torch.is_tensor(v) and v.dim() == 3 else v
                                      for key, v in st.items()}
    opt.load_state_dict(ostate)
    return resume["history"], resume["epoch"]


def make_windows(seqs, L, rng, random_offset=True):
    """(seq index, start) windows of L+1 frames covering every sequence once (short ones padded)."""
    out = []
    for i, d in enumerate(seqs):
        n = len(d["x"])
        if n <= L + 1:
            out.append((i, 0))
            continue
        off = int(rng.integers(0, L)) if random_offset else 0
        starts = list(range(off, n - L - 1, L)) or [0]
        if off > 0:
            starts = [0] + starts if rng.random() < off / L else starts
        out += [(i, s) for s in starts]
    return out


def batch_from(seqs, wins, cfg, rng, train=True):
    L = cfg.seq_len
    B, D = len(wins), seqs[0]["x"].shape[1]
    S = len(cfg.styles)
    xs = np.zeros((B, L + 1, D), np.float32)
    cs = np.zeros((B, L + 1, cfg.control_points), np.float32)
    mask = np.zeros((B, L), np.float32)
    on = np.ones(B, np.float32)
    if train:
        on = (rng.random(B) < cfg.control_p).astype(np.float32)
    style = np.zeros((B, S), np.float32)
    for b, (i, s) in enumerate(wins):
        d = seqs[i]
        seg = d["x"][s:s + L + 1]
        n = len(seg)
        xs[b, :n] = seg
        xs[b, n:] = seg[-1]
        cs[b, :n] = d["ctrl"][s:s + n]
        mask[b, cfg.seed_frames:n - 1] = 1.0
        style[b, d["style_id"]] = 1.0
    x_in, target, ctrl = xs[:, :-1], xs[:, 1:].copy(), cs[:, 1:]
    parts = [ctrl * on[:, None, None], np.broadcast_to(on[:, None, None], (B, L, 1)),
             np.broadcast_to(style[:, None], (B, L, S))]
    if cfg.beat_phase:     # the phase of frame t (the frame being predicted), on for a share of windows
        ph = np.zeros((B, L + 1, 2), np.float32)
        for b, (i, s) in enumerate(wins):
            seg = seqs[i]["phase"][s:s + L + 1]
            ph[b, :len(seg)] = seg
        ph_on = (rng.random(B) < cfg.beat_phase_p) if train else np.ones(B, bool)
        parts.append(ph[:, 1:] * ph_on[:, None, None])
    cond = np.concatenate(parts, axis=-1)
    x_in = x_in.copy()
    if train and cfg.noise_sigma > 0:
        x_in[..., :-2] += rng.normal(0, cfg.noise_sigma, x_in[..., :-2].shape)
        target[..., :-2] += rng.normal(0, cfg.noise_sigma, target[..., :-2].shape)
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
    return t(x_in), t(cond), t(target), t(mask)


def evaluate(model, seqs, cfg, rng):
    """Teacher-forced validation NLL with the control on, no noise/dropout."""
    val = [d for d in seqs if d["valid"]]
    if not val:
        return float("nan")
    wins = make_windows(val, cfg.seq_len, rng, random_offset=False)
    model.eval()
    tot, n = 0.0, 0.0
    with torch.no_grad():
        for k in range(0, len(wins), cfg.batch):
            x, c, y, m = batch_from(val, wins[k:k + cfg.batch], cfg, rng, train=False)
            mu, ls, lg, _ = model(x, c)
            _, parts = losses(mu, ls, lg, y, m, cfg)
            w = float(m.sum())
            tot += parts["nll"] * w
            n += w
    model.train()
    return tot / max(n, 1.0)


def plot(history, path):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(ep, [h["train_nll"] for h in history], label="train NLL")
    ax.plot(ep, [h["val_nll"] for h in history], label="validation NLL")
    ax.plot(ep, [h["train_bce"] for h in history], label="train contact BCE")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (per dimension)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None, extra_loss=None):
    """extra_loss: None, or a function (checkpoint or None, stats, log) -> None or term, where term(x_clean,
    c, mu, log_sigma, mask) -> (weighted loss tensor, float to log as train_<name>, name): how an
    experiment adds to the loss (training/experiments/prune.py distils with it); the shipped recipe adds nothing."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="cpu", choices=sorted(config_mod.PRESETS))
    ap.add_argument("--run-dir", default="runs/cpu", help="checkpoint, logs and loss curves go here")
    ap.add_argument("--epochs", type=int)
    ap.add_argument("--max-minutes", type=float)
    ap.add_argument("--data-dir", default=data_mod.DATA_DIR)
    ap.add_argument("--limit-seqs", type=int, default=0, help="use only the first N sequences (tests)")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--lr-drop-at", type=float, help="share of the epochs after which lr / 10")
    ap.add_argument("--beat-phase", action="store_true",
                    help="add the beat-phase control input (a resumed run without it gets zero weights for it)")
    ap.add_argument("--phase-warmup", type=int, default=0,
                    help="with --beat-phase on a run without it: epochs that train only the new inputs' weights")
    args = ap.parse_args(argv)

    ddp = "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1
    rank, world = 0, 1
    if ddp:
        dist.init_process_group("gloo")
        rank, world = dist.get_rank(), dist.get_world_size()
    if args.threads:
        torch.set_num_threads(args.threads)
    elif ddp:
        torch.set_num_threads(max(1, (os.cpu_count() or 2) // world))
    os.makedirs(args.run_dir, exist_ok=True)
    ckpt_path = os.path.join(args.run_dir, "last.pt")
    log_f = open(os.path.join(args.run_dir, "train.log"), "a") if rank == 0 else None

    def log(msg):
        if rank == 0:
            print(msg, flush=True)
            log_f.write(msg + "\n")
            log_f.flush()

    resume = torch.load(ckpt_path, map_location="cpu", weights_only=False) if os.path.exists(ckpt_path) else None
    if resume:
        cfg = config_mod.Config.from_dict(resume["config"])
        log(f"resuming {ckpt_path} at epoch {resume['epoch']}")
    else:
        cfg = config_mod.get(args.preset)
    over = {}
    if args.epochs:
        over["epochs"] = args.epochs
    if args.max_minutes is not None:
        over["max_minutes"] = args.max_minutes
    if args.lr_drop_at is not None:
        over["lr_drop_at"] = args.lr_drop_at
    if args.beat_phase:
        if resume and not cfg.beat_phase and args.phase_warmup:
            over["phase_warmup_until"] = resume["epoch"] + args.phase_warmup
        over["beat_phase"] = True
    if over:
        import dataclasses
        cfg = dataclasses.replace(cfg, **over)

    torch.manual_seed(cfg.seed + rank)
    rng = np.random.default_rng(cfg.seed + 1000 * rank + (resume["epoch"] if resume else 0))
    skel, seqs, summary = data_mod.load_dataset(cfg.fps, args.data_dir, log=log)
    if args.limit_seqs:
        seqs = [d for d in seqs if not d["valid"]][:args.limit_seqs] + [d for d in seqs if d["valid"]][:2]
    styles_present = [s for s in cfg.styles if any(d["style"] == s for d in seqs)]
    if not styles_present:
        raise SystemExit("no training sequences")
    stats = prepare(seqs, cfg, resume["stats"] if resume else None)
    if cfg.beat_phase:
        add_beat_phase(seqs, skel, cfg.fps)
    train = [d for d in seqs if not d["valid"]]
    D = train[0]["x"].shape[1]
    model = TCLSTM(cfg, D, len(cfg.styles))
    opt = torch.optim.RMSprop(model.parameters(), lr=cfg.lr)
    history, start_epoch = restore(resume, model, opt)
    term = extra_loss(resume, stats, log) if extra_loss is not None else None
    # the last block's residual 1x1 conv feeds nothing (only skips are summed): tell DDP
    net = torch.nn.parallel.DistributedDataParallel(model, find_unused_parameters=True) if ddp else model
    n_params = sum(p.numel() for p in model.parameters())
    log(f"preset {cfg.preset}: {n_params / 1e6:.2f} M parameters, {len(train)} training sequences "
        f"({sum(len(d['x']) for d in train)} frames incl. mirrors), {sum(d['valid'] for d in seqs)} validation")
    t_start = time.time()
    elapsed_before = resume.get("wall_seconds", 0.0) if resume else 0.0
    try:
        from tqdm import tqdm
    except ImportError:
        tqdm = None

    def save(epoch):
        if rank != 0:
            return
        state = {"config": cfg.to_dict(), "model": model.state_dict(), "optimizer": opt.state_dict(),
                 "epoch": epoch, "history": history, "stats": stats, "skeleton": skel.to_dict(),
                 "feature_dim": D, "data_summary": summary,
                 "wall_seconds": elapsed_before + time.time() - t_start}
        torch.save(state, ckpt_path + ".tmp")
        os.replace(ckpt_path + ".tmp", ckpt_path)
        with open(os.path.join(args.run_dir, "loss.csv"), "w", newline="") as f:
            fields = list(dict.fromkeys(k for h in history for k in h))  # a resumed run may add train_kl
            w = csv.DictWriter(f, fieldnames=fields)
            w.writeheader()
            w.writerows(history)
        plot(history, os.path.join(args.run_dir, "loss.png"))

    stopped_early = False
    for epoch in range(start_epoch, cfg.epochs):
        # a grown beat-phase input first learns alone at the full rate, the trained model held
        phase_only = cfg.beat_phase and epoch < cfg.phase_warmup_until
        lr = cfg.lr * (0.1 if epoch >= int(cfg.lr_drop_at * cfg.epochs) and not phase_only else 1.0)
        for g in opt.param_groups:
            g["lr"] = lr
        for name, p in model.named_parameters():
            p.requires_grad_(not phase_only or name.endswith("cond.weight"))
        ep_rng = np.random.default_rng(cfg.seed + epoch)  # same windows and order on every rank
        wins = make_windows(train, cfg.seq_len, ep_rng)
        order = ep_rng.permutation(len(wins))
        wins = [wins[i] for i in order][rank::world]
        n_batches = max(1, math.ceil(len(wins) / cfg.batch))
        if ddp:  # every rank must run the same number of steps
            t = torch.tensor([n_batches])
            dist.all_reduce(t, op=dist.ReduceOp.MIN)
            n_batches = int(t)
        it = range(n_batches)
        if tqdm is not None and rank == 0:
            it = tqdm(it, desc=f"epoch {epoch + 1}/{cfg.epochs}", leave=False, file=sys.stderr)
        sums = {"nll": 0.0, "smooth": 0.0, "bce": 0.0}
        for k in it:
            bw = wins[k * cfg.batch:(k + 1) * cfg.batch]
            x, c, y, m = batch_from(train, bw, cfg, rng)
            x_clean = x
            x = torch.nn.functional.dropout(x, cfg.input_dropout, training=True)
            mu, ls, lg, _ = net(x, c)
            loss, parts = losses(mu, ls, lg, y, m, cfg)
            if term is not None:
                extra, value, name = term(x_clean, c, mu, ls, m)
                loss = loss + extra
                parts[name] = value
                sums.setdefault(name, 0.0)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if phase_only:
                for blk in model.blocks:
                    blk.cond.weight.grad[:, :-2] = 0.0
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            for key in sums:
                sums[key] += parts[key] / n_batches
        val = evaluate(model, seqs, cfg, rng) if rank == 0 else float("nan")
        wall = elapsed_before + time.time() - t_start
        history.append({"epoch": epoch + 1, "lr": lr, "train_nll": sums["nll"], "train_smooth": sums["smooth"],
                        "train_bce": sums["bce"], "val_nll": val, "wall_min": wall / 60.0})
        kl_msg = ""
        for name in set(sums) - {"nll", "smooth", "bce"}:
            history[-1][f"train_{name}"] = sums[name]
            kl_msg += f"  {name} {sums[name]:.4f}"
        log(f"epoch {epoch + 1:4d}/{cfg.epochs}  lr {lr:.1e}  train nll {sums['nll']:+.4f}  smooth {sums['smooth']:.4f}  "
            f"bce {sums['bce']:.4f}{kl_msg}  val nll {val:+.4f}  {wall / 60:.1f} min")
        save(epoch + 1)
        if cfg.max_minutes and wall / 60.0 > cfg.max_minutes and epoch + 1 < cfg.epochs:
            log(f"stopping after {wall / 60:.1f} min (max_minutes {cfg.max_minutes}); resume to continue")
            stopped_early = True
            break
    if ddp:
        # the DDP reducer holds the process group: let go of it on every rank at the same point,
        # or a rank exiting while gloo threads still run aborts ("terminate called ...")
        dist.barrier()
        del net
        gc.collect()
        dist.destroy_process_group()
    if rank == 0:
        log(json.dumps({"done": not stopped_early, "epochs": len(history)}))
    return history


if __name__ == "__main__":
    main()
