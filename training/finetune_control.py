"""Fine-tune the bundled TC-LSTM so that its own free-running takes follow the melody control.

    python training/finetune_control.py --run-dir runs/ft --minutes 60     # resumes <run>/last.pt
    python training/finetune_control.py --run-dir runs/ft --export dance_synth_addon/weights/tclstm.npz

Why: trained teacher forced, the model sees real history, from which the next frame is mostly
predictable, and learns to lean on the melody control only weakly; at synthesis time it sees its
own history and the control has to do the work (open-loop r ~ 0.1, closed loop ~ 0.7,
benchmarks/RESULTS_control.md). Each step here adds, to train.py's own loss on a data batch
(which keeps the dance realistic), a melody loss on the model's own takes:
  1. from 30 real seed frames the current weights dance freely for the rest of a training window,
     in the sampling loop synthesis runs (core.sampling.sample_frames: ControlLoop at --control-gain
     and --control-integral, by default those the shipped weights were tuned with: gain 4, no
     integral; EnergyGuard in random takes; the window's own melody line as the request);
  2. a torch pass over that own history with the same control inputs re-derives the sampled frames
     (mean + spread x the same draws) with gradients;
  3. the loss is the squared difference, in units of the style's melody spread, between the
     request and the melody level of those frames (joint speeds of the melody joints, both
     Gaussian-smoothed over LEVEL_SIGMA_S (--level-sigma) so that the step rhythm itself is not penalised).
Requests are training-split dances' own lines; drawn shapes, music, the example song and the
validation dances and their songs stay held out. The defaults are the shipped recipe; what was
tried beside it is in docs/experiments.md.
Progress goes to <run>/finetune.log; checkpoints every few minutes.
"""
import argparse
import json
import os
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from training import data as data_mod, kinematics, train as train_mod  # noqa: E402
from training.model import from_weights, losses  # noqa: E402
from dance_synth_addon.core import features, melody, sampling, synth, weights as wmod  # noqa: E402
from dance_synth_addon.core.skeleton import Skeleton  # noqa: E402

LEVEL_SIGMA_S = 0.5     # smoothing of requested and produced level in the melody loss
WINDOW = 240            # frames per own take (8 s: 30 seed + 210 free)
KINETIC_SIGMA = 1.5     # frames: positions smoothed before the kinetic term, so jitter cannot meet it


def weights_tensors(model, base_tensors):
    """The model's current tensors in the weights-file layout, with the base file's seed clips."""
    t = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in model.state_dict().items()}
    t["seeds"], t["seed_styles"] = base_tensors["seeds"], base_tensors["seed_styles"]
    return t


def runtime_model(model, base_tensors, meta):
    return synth.Model(loaded=(weights_tensors(model, base_tensors), meta))


RECIPE_GAIN = 4.0        # control loop of the own takes the shipped weights were tuned with ...
RECIPE_INTEGRAL = 0.0    # ... (synthesis has run gain 8 with the integral since; see the model card)


def own_takes(rt, seqs, wins, style, seed, stretch=(1.0, 1.6), gain=RECIPE_GAIN, integral=RECIPE_INTEGRAL,
              random=False):
    """Free-running takes from the windows' seed frames, requesting each window's melody line with its
    swing about the style's mean stretched by a random factor in `stretch` (8 s of a dance spans less
    of the style's range than a drawn curve, which fit_to_style maps onto its 5th..95th percentiles);
    random: control off (random dance, EnergyGuard), requests None.
    -> own frames X (B, L, D), control inputs C (B, L, K), draws E (B, L, Dc), requests (B, L)."""
    B, L, S, D = len(wins), WINDOW, rt.seed_frames, rt.D
    X = np.zeros((B, L, D), np.float32)
    req = np.zeros((B, L))
    rng = np.random.default_rng(seed)
    mean = float(rt.melody_stats[style]["mean"])
    for b, (i, s) in enumerate(wins):
        X[b, :S] = seqs[i]["x"][s:s + S]
        req[b] = np.maximum(mean + (seqs[i]["melody"][s:s + L] - mean) * rng.uniform(*stretch), 0.0)
    req[:, :S] = np.asarray([seqs[i]["melody"][s:s + S] for i, s in wins])   # the seed frames' own level
    rec = sampling.Record(B, L, rt.net.cond_dim, D - 2)
    st = sampling.Settings(control_gain=gain, control_integral=integral)
    sampling.run(sampling.sample_frames(rt, style, X, None if random else req,
                                        [np.random.default_rng([seed, b]) for b in range(B)], st, record=rec))
    return X, rec.C, rec.E, (None if random else req)


def smooth(x, sigma):
    """Gaussian smoothing along the last axis of (B, T), edge padding (melody.gaussian_smooth in torch)."""
    r = int(np.ceil(4 * sigma))
    k = torch.exp(-0.5 * (torch.arange(-r, r + 1, dtype=x.dtype) / sigma) ** 2)
    k = (k / k.sum()).view(1, 1, -1)
    return F.conv1d(F.pad(x[:, None], (r, r), mode="replicate"), k)[:, 0]


def own_outputs(model, X, C):
    """mu, log_sigma of the model over its own takes (frames 1..L-1), with gradients."""
    mu, ls, _, _ = model(torch.from_numpy(X[:, :-1]), torch.from_numpy(C[:, 1:]))
    return mu, ls


def own_sample(rt, outputs, E):
    """The free frames S..L-1 of the own takes re-derived with gradients (normalised): mean + spread x
    the draws the numpy takes used; outputs from own_outputs."""
    mu, ls = outputs                                                                 # frames 1..L-1
    return (mu + ls.exp() * torch.from_numpy(E[:, 1:]))[:, rt.seed_frames - 1:]


def torch_numpy_gap(rt, X, sample):
    """|torch sample - numpy sample| max over the own takes' free frames (own_sample re-derives X)."""
    return float((sample.detach() - torch.from_numpy(X[:, rt.seed_frames:, :rt.D - 2])).abs().max())


def melody_loss(rt, X, sample, req, style, level_sigma_s=LEVEL_SIGMA_S):
    """sample: the own takes' free frames from own_sample -> (loss, torch_numpy_gap, produced/requested
    level ratio)."""
    S = rt.seed_frames
    gap = torch_numpy_gap(rt, X, sample)
    sp = features.melody_speed_index(rt.skel)
    v = sample[..., torch.from_numpy(sp.ravel())].view(*sample.shape[:2], *sp.shape)
    v = v * torch.from_numpy(rt.std[sp]) + torch.from_numpy(rt.mean[sp])
    level = v.norm(dim=-1).sum(-1)                                                   # (B, T') m/s
    sig = level_sigma_s * rt.fps
    want = torch.from_numpy(req[:, S:]).float()
    spread = float(rt.melody_stats[style]["std"])
    a, b = smooth(level, sig), smooth(want, sig)
    loss = (((a - b) / spread) ** 2).mean()
    return loss, gap, float(a.detach().mean() / b.mean())


def _smooth_time(x, sigma):
    """Gaussian smoothing along axis 1 of (B, T, ...), edge padding."""
    B, T = x.shape[:2]
    flat = x.reshape(B, T, -1).transpose(1, 2).reshape(-1, T)
    return smooth(flat, sigma).reshape(B, -1, T).transpose(1, 2).reshape(x.shape)


def log_kinetic(skel, x, fps):
    """Unnormalised feature frames (B, T, D) -> (B, 3J) log kinetic features (evaluate.kinetic_features:
    per joint horizontal / vertical kinetic energy, mean acceleration) of the positions smoothed over
    KINETIC_SIGMA frames."""
    pos, _ = kinematics.joint_positions(skel, x)
    return torch.log(kinematics.kinetic_features(_smooth_time(pos, KINETIC_SIGMA), fps) + 1e-6)


def kinetic_reference(skel, fps, seqs, styles, frames):
    """Per style, the mean log kinetic features of its training dances' windows of `frames`, half-overlapping
    (mirrored copies included, as the model trains on them) -> {style: (3J,) tensor}."""
    out = {}
    with torch.no_grad():
        for st in styles:
            wins = [torch.from_numpy(d["features"][s:s + frames].astype(np.float64))
                    for d in seqs if not d["valid"] and d["style"] == st
                    for s in range(0, len(d["features"]) - frames + 1, frames // 2)]
            if wins:
                out[st] = log_kinetic(skel, torch.stack(wins), fps).mean(0).float()
    return out


def kinetic_loss(rt, sample, ref, profile=False):
    """sample: own takes' free frames from own_sample (normalised) -> (loss, per-feature log ratio (3J,)):
    the squared log ratio of the batch's mean log kinetic features to the style's training dances'
    (kinetic_reference), averaged over joints and kinds, so each joint moves with its style's energy
    and acceleration. profile: each kind's mean log ratio over joints is left out (melody-driven
    takes, whose overall level is the request's, keep only how it is shared among the joints)."""
    Dc = rt.D - 2
    x = sample * torch.from_numpy(rt.std[:Dc]) + torch.from_numpy(rt.mean[:Dc])
    diff = log_kinetic(rt.skel, x.double(), rt.fps).float().mean(0) - ref
    if profile:
        k = diff.view(3, -1)
        diff = (k - k.mean(1, keepdim=True)).reshape(-1)
    return (diff ** 2).mean(), diff.detach()


def style_columns_only(model, meta, styles):
    """Train only the named styles' columns of the control 1x1 convs: the style one-hot reaches the
    network through them alone, so every other style's takes stay bit for bit what they were.
    -> the column indices."""
    chans = wmod.control_channels(meta["config"], meta["styles"])
    cols = [chans.index(f"style_{st}") for st in styles]
    mask = torch.zeros(model.cond_dim)
    mask[cols] = 1.0
    for p in model.parameters():
        p.requires_grad_(False)
    for blk in model.blocks:
        w = blk.cond.weight                                  # (2 ch, cond, 1)
        w.requires_grad_(True)
        w.register_hook(lambda g: g * mask.view(1, -1, 1))
    return cols


def quick_r(rt, seqs):
    """Mean Pearson r of 20 s takes on two held-out validation lines and the example song (a progress
    signal only; benchmarks/control.py is the measurement)."""
    from dance_synth_addon.core import audio
    y, sr = audio.load(os.path.join(ROOT, "examples", "example_song.wav"))
    music = melody.music_melody_line(y, sr, rt.fps)
    n = int(20 * rt.fps)
    cases = [("waltz", music[:n], "music"), ("salsa", music[:n], "music")]
    cases += [(d["style"], d["melody"][:n].astype(np.float64), "curve") for d in seqs
              if d["valid"] and not d["mirrored"] and d["name"] in ("DANCE_W_23", "60_14")]
    rs = [m.info["melody_r"] for st, line, source in cases
          for m in synth.generate(st, len(line) / rt.fps, seed=1, takes=2, melody=line, model=rt, foot_lock=False,
                                  melody_source=source)]
    return float(np.mean(rs))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run-dir", default="runs/ft")
    ap.add_argument("--weights", default=wmod.DEFAULT_PATH, help="the weights to start from")
    ap.add_argument("--minutes", type=float, default=60.0, help="wall time of this run (resumable)")
    ap.add_argument("--max-iterations", type=int, default=249,
                    help="stop after this many iterations (249: the shipped weights; 0 = until --minutes)")
    ap.add_argument("--melody-weight", type=float, default=1.0, help="x the melody loss (1.0: the shipped recipe)")
    ap.add_argument("--lr", type=float, default=3e-5, help="Adam learning rate (3e-5: the shipped recipe)")
    ap.add_argument("--own-batch", type=int, default=12)
    ap.add_argument("--kinetic-weight", type=float, default=0.0,
                    help="x the kinetic term on own takes (each joint's energy and acceleration against its "
                         "style's training dances; 0: off, the shipped recipe)")
    ap.add_argument("--random-share", type=float, default=0.0,
                    help="share of iterations whose own takes are random dances (kinetic term only)")
    ap.add_argument("--styles", default="", help="comma-separated: data and own takes of these styles only")
    ap.add_argument("--style-columns-only", action="store_true",
                    help="train only --styles' control-conv columns (the other styles stay unchanged)")
    ap.add_argument("--control-gain", type=float, default=RECIPE_GAIN,
                    help=f"control loop gain of the own takes (default {RECIPE_GAIN:g}, the shipped weights' recipe; "
                         f"synthesis runs {synth.CONTROL_GAIN:g})")
    ap.add_argument("--control-integral", type=float, default=RECIPE_INTEGRAL,
                    help=f"weight of the loop's leaky integral in the own takes (default {RECIPE_INTEGRAL:g}, the "
                         "shipped weights' recipe)")
    ap.add_argument("--eval-every", type=int, default=60, help="iterations between quick r checks")
    ap.add_argument("--export", help="write the fine-tuned weights here and stop")
    ap.add_argument("--limit-seqs", type=int, default=0, help="use only the first N sequences (tests)")
    a = ap.parse_args(argv)
    os.makedirs(a.run_dir, exist_ok=True)
    log_f = open(os.path.join(a.run_dir, "finetune.log"), "a")

    def log(msg):
        print(msg, flush=True)
        log_f.write(msg + "\n")
        log_f.flush()

    ckpt = os.path.join(a.run_dir, "last.pt")
    ck = torch.load(ckpt, map_location="cpu", weights_only=False) if os.path.exists(ckpt) else None
    if ck is not None and ck["args"]["weights"] != a.weights:
        log(f"the run started from {ck['args']['weights']}: using it, not {a.weights}")
        a.weights = ck["args"]["weights"]        # a resume or export continues the run's own base
    if ck is not None:                           # ... and trains (or exports) the same parameters
        a.styles = ck["args"].get("styles", "")
        a.style_columns_only = ck["args"].get("style_columns_only", False)
    base_tensors, meta = wmod.load(a.weights)
    model = from_weights(base_tensors, meta).train()
    cfg = model.cfg
    only = [st for st in a.styles.split(",") if st]
    if set(only) - set(cfg.styles):
        ap.error(f"--styles: not in the weights: {', '.join(sorted(set(only) - set(cfg.styles)))}")
    if a.style_columns_only:
        if not only:
            ap.error("--style-columns-only needs --styles")
        style_columns_only(model, meta, only)
    trainable = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(trainable, lr=a.lr)
    it, hist, wall0 = 0, [], 0.0
    if ck is not None:
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        it, hist, wall0 = ck["iteration"], ck["history"], ck["wall_seconds"]
        log(f"resuming {ckpt} at iteration {it}")
    if a.export:
        m2 = dict(meta)
        m2["training"] = dict(meta.get("training", {}))
        run_args = ck["args"] if ck is not None else vars(a)       # the training run's settings
        m2["training"]["finetune_control"] = {
            "iterations": it, "wall_minutes": wall0 / 60.0, "level_sigma_s": LEVEL_SIGMA_S, "window": WINDOW,
            **{k: run_args.get(k, 0.0) for k in ("melody_weight", "lr", "own_batch", "control_gain", "control_integral",
                                                 "kinetic_weight", "random_share", "styles", "style_columns_only")},
            "kinetic_sigma": KINETIC_SIGMA,
            "history_tail": hist[-5:]}
        if "finetune_control" in meta.get("training", {}):      # started from fine-tuned weights
            m2["training"]["finetune_control"]["previous"] = meta["training"]["finetune_control"]
        wmod.save(a.export, weights_tensors(model, base_tensors), m2)
        log(f"wrote {a.export} (iteration {it})")
        return
    stats = train_mod.stats_of_weights(meta)
    dskel, seqs, _ = data_mod.load_dataset(cfg.fps, log=lambda *_: None)
    seqs = [d for d in seqs if d["style"] in cfg.styles]
    if a.limit_seqs:
        seqs = [d for d in seqs if not d["valid"]][:a.limit_seqs] + [d for d in seqs if d["valid"]][:2]
    train_mod.prepare(seqs, cfg, stats)
    if cfg.beat_phase:
        train_mod.add_beat_phase(seqs, dskel, cfg.fps)
    train = [d for d in seqs if not d["valid"] and (not only or d["style"] in only)]
    # own-take windows per style: (sequence index, start), half-overlapping, training split only
    cands = {st: [(i, s) for i, d in enumerate(seqs) if not d["valid"] and d["style"] == st
                  for s in range(0, len(d["x"]) - WINDOW, WINDOW // 2)] for st in cfg.styles}
    styles = [st for st in cfg.styles if cands[st] and (not only or st in only)]
    kin_ref = kinetic_reference(Skeleton.from_dict(meta["skeleton"]), float(meta["fps"]), seqs, styles,
                                WINDOW - cfg.seed_frames) \
        if a.kinetic_weight else {}
    rng = np.random.default_rng(1000 + it)
    torch.manual_seed(1000 + it)                          # input dropout: repeatable runs
    t_start, last_save = time.time(), time.time()

    def save():
        state = {"model": model.state_dict(), "optimizer": opt.state_dict(), "iteration": it, "history": hist,
                 "wall_seconds": wall0 + time.time() - t_start, "args": vars(a)}
        torch.save(state, ckpt + ".tmp")
        os.replace(ckpt + ".tmp", ckpt)

    if it == 0:
        r0 = quick_r(runtime_model(model, base_tensors, meta), seqs)
        hist.append({"iteration": 0, "quick_r": r0})
        log(f"start: quick r {r0:.3f}")
    it0 = it
    while time.time() - t_start < a.minutes * 60 and not (a.max_iterations and it - it0 >= a.max_iterations):
        # the data loss of train.py (teacher forced)
        wins = train_mod.make_windows(train, cfg.seq_len, rng)
        bw = [wins[i] for i in rng.choice(len(wins), min(cfg.batch, len(wins)), replace=False)]
        x, c, y, m = train_mod.batch_from(train, bw, cfg, rng)
        x = F.dropout(x, cfg.input_dropout, training=True)
        mu, ls, lg, _ = model(x, c)
        l_data, parts = losses(mu, ls, lg, y, m, cfg)
        # the melody loss on own takes of one style
        style = styles[int(rng.integers(len(styles)))]
        cand = cands[style]
        ow = [cand[j] for j in rng.choice(len(cand), min(a.own_batch, len(cand)), replace=False)]
        rt = runtime_model(model, base_tensors, meta)
        random = bool(rng.random() < a.random_share)
        t0 = time.time()
        with torch.no_grad():
            X, C, E, req = own_takes(rt, seqs, ow, style, int(rng.integers(1 << 30)), gain=a.control_gain,
                                     integral=a.control_integral, random=random)
        t_own = time.time() - t0
        out = own_outputs(model, X, C)
        sample = own_sample(rt, out, E)
        if random:
            l_mel, ratio = torch.zeros(()), None
            gap = torch_numpy_gap(rt, X, sample)
        else:
            l_mel, gap, ratio = melody_loss(rt, X, sample, req, style)
        loss = l_data + a.melody_weight * l_mel
        kin = {}
        if a.kinetic_weight:
            l_kin, diff = kinetic_loss(rt, sample, kin_ref[style], profile=not random)
            loss = loss + a.kinetic_weight * l_kin
            J = len(rt.skel.names)
            kin = {"kinetic": float(l_kin.detach()), "hips_acc_ratio": float(diff[2 * J].exp()),
                   "acc_ratio": float(diff[2 * J:].exp().mean()), "energy_ratio": float(diff[:2 * J].exp().mean())}
        for g in opt.param_groups:
            g["lr"] = a.lr * min(1.0, (it + 1) / 30.0)          # warm-up: Adam's moments start empty
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(trainable, cfg.grad_clip)
        opt.step()
        it += 1
        row = {"iteration": it, "nll": parts["nll"], "bce": parts["bce"], "melody": float(l_mel.detach()),
               "level_ratio": ratio, "style": style, "random": random, **kin, "torch_numpy_gap": gap,
               "own_take_s": t_own, "minutes": (wall0 + time.time() - t_start) / 60.0}
        if it % a.eval_every == 0:
            model.eval()
            row["val_nll"] = train_mod.evaluate(model, seqs, cfg, rng)
            row["quick_r"] = quick_r(runtime_model(model, base_tensors, meta), seqs)
            model.train()
        hist.append(row)
        log(json.dumps(row))
        if time.time() - last_save > 180:
            save()
            last_save = time.time()
    save()
    log(f"stopped at iteration {it}, {(wall0 + time.time() - t_start) / 60:.1f} min")


if __name__ == "__main__":
    main()
