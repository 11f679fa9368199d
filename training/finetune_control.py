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
With --teacher (a larger model, e.g. the one a smaller model was pruned from), the step also adds
KL(teacher || model) over the own takes' free frames: the teacher's next-frame distribution from
where the model's own dance has gone, in random takes (--random-share) as in controlled ones.
With --foot-weight, the step also adds the own takes' PFC (EDGE's physical foot contact score,
evaluate.pfc: both feet sliding while the root accelerates), from feet decoded in torch
(training/kinematics), so that following a melody does not cost foot contact.
Requests are training-split dances' own lines and (--music-share) the music melody lines of their
songs, mapped onto the style exactly as at synthesis; drawn shapes, the example song and the
validation dances and their songs stay held out.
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
from training.model import distill_kl, from_weights, load_teacher, losses  # noqa: E402
from dance_synth_addon.core import features, melody, sampling, synth, weights as wmod  # noqa: E402

LEVEL_SIGMA_S = 0.5     # smoothing of requested and produced level in the melody loss
WINDOW = 240            # frames per own take (8 s: 30 seed + 210 free)


def weights_tensors(model, base_tensors):
    """The model's current tensors in the weights-file layout, with the base file's seed clips."""
    t = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in model.state_dict().items()}
    t["seeds"], t["seed_styles"] = base_tensors["seeds"], base_tensors["seed_styles"]
    return t


def runtime_model(model, base_tensors, meta):
    return synth.Model(loaded=(weights_tensors(model, base_tensors), meta))


def training_songs(seqs, fps):
    """Music melody lines (model rate) of the Tang songs danced in the training split and in no
    validation dance, whole songs -> [line]."""
    return [melody.music_melody_line(y, 22050, fps)
            for _, _, y in data_mod.tang_songs(seqs, valid=False, from_dance_start=False)]


def music_requests(rt, style, songs, B, share, rng, mapping="linear"):
    """Per take, with probability `share`, a window of a random song mapped onto the style, "linear"
    (synth.requested_line's "curve" mapping: the shipped weights' recipe, from before synthesis
    mapped music by rank) or "rank" (as synthesis maps music now); otherwise None."""
    out = []
    for _ in range(B):
        line = songs[int(rng.integers(len(songs)))] if songs and rng.random() < share else None
        if line is not None and len(line) > WINDOW:
            s = int(rng.integers(len(line) - WINDOW))
            line = synth.requested_line(rt, style, line[s:s + WINDOW], WINDOW,
                                        source="music" if mapping == "rank" else "curve")
        out.append(line if line is not None and len(line) == WINDOW else None)
    return out


RECIPE_GAIN = 4.0        # control loop of the own takes the shipped weights were tuned with ...
RECIPE_INTEGRAL = 0.0    # ... (synthesis has run gain 8 with the integral since; see the model card)


def own_takes(rt, seqs, wins, style, seed, stretch=(1.0, 1.6), control=True, music=None, gain=RECIPE_GAIN,
              integral=RECIPE_INTEGRAL):
    """Free-running takes from the windows' seed frames, requesting each window's melody line with its
    swing about the style's mean stretched by a random factor in `stretch` (8 s of a dance spans less
    of the style's range than a drawn curve, which fit_to_style maps onto its 5th..95th percentiles),
    or music[b] where given (a requested line in style units, from music_requests).
    control=False: random takes (control off, as synthesis without a melody); the window's own line,
    unstretched, is then only the reference the loss compares with, so random takes keep the data's
    energy rather than drift with the controlled ones.
    -> own frames X (B, L, D), control inputs C (B, L, K), draws E (B, L, Dc), requests (B, L)."""
    B, L, S, D = len(wins), WINDOW, rt.seed_frames, rt.D
    X = np.zeros((B, L, D), np.float32)
    req = np.zeros((B, L))
    rng = np.random.default_rng(seed)
    mean = float(rt.melody_stats[style]["mean"])
    for b, (i, s) in enumerate(wins):
        X[b, :S] = seqs[i]["x"][s:s + S]
        k = rng.uniform(*stretch) if control else 1.0
        req[b] = np.maximum(mean + (seqs[i]["melody"][s:s + L] - mean) * k, 0.0)
        if control and music is not None and music[b] is not None:
            req[b] = music[b]
    req[:, :S] = np.asarray([seqs[i]["melody"][s:s + S] for i, s in wins])   # the seed frames' own level
    rec = sampling.Record(B, L, rt.net.cond_dim, D - 2)
    st = sampling.Settings(control_gain=gain, control_integral=integral)
    sampling.run(sampling.sample_frames(rt, style, X, req if control else None,
                                        [np.random.default_rng([seed, b]) for b in range(B)], st, record=rec))
    C, E = rec.C, rec.E
    return X, C, E, req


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


def own_distill_loss(mu, ls, teacher, X, C, seed_frames):
    """KL(teacher || model) over the free frames of the model's own takes: the teacher says what it
    would dance next from where the model's own dance has gone (on-policy distillation)."""
    with torch.no_grad():
        t_mu, t_ls = own_outputs(teacher, X, C)
    mask = torch.zeros(mu.shape[:2])
    mask[:, seed_frames - 1:] = 1.0                                                 # frames S..L-1
    return distill_kl(mu, ls, t_mu, t_ls, mask)


def own_sample(rt, outputs, E):
    """The free frames S..L-1 of the own takes re-derived with gradients (normalised): mean + spread x
    the draws the numpy takes used; outputs from own_outputs."""
    mu, ls = outputs                                                                 # frames 1..L-1
    return (mu + ls.exp() * torch.from_numpy(E[:, 1:]))[:, rt.seed_frames - 1:]


def foot_loss(rt, sample):
    """EDGE's PFC (x 10^4, evaluate.pfc) of the own takes' free frames, mean over takes: both feet moving
    while the root accelerates, from the decoded feet (training/kinematics), so the gradient reaches the
    rotations synthesis decodes, not only the velocity features."""
    Dc = rt.D - 2
    x = sample * torch.from_numpy(rt.std[:Dc]).float() + torch.from_numpy(rt.mean[:Dc]).float()
    feet, root = kinematics.foot_positions(rt.skel, x)
    return kinematics.pfc(feet, root, rt.fps).mean()


def melody_loss(rt, X, sample, req, style, level_sigma_s=LEVEL_SIGMA_S):
    """sample: the own takes' free frames from own_sample -> (loss, |torch sample - numpy sample| max,
    produced/requested level ratio)."""
    S = rt.seed_frames
    Dc = rt.D - 2
    gap = float((sample.detach() - torch.from_numpy(X[:, S:, :Dc])).abs().max())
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
    ap.add_argument("--random-share", type=float, default=0.0,
                    help="share of steps whose own takes are random (control off), against drift of random mode")
    ap.add_argument("--level-sigma", type=float, default=LEVEL_SIGMA_S,
                    help="seconds of smoothing of requested and produced level in the melody loss")
    ap.add_argument("--music-share", type=float, default=0.0,
                    help="share of controlled own takes that request a training song's music line")
    ap.add_argument("--music-map", choices=("linear", "rank"), default="linear",
                    help="how those lines map onto the style: linear (the shipped weights' recipe) or by rank "
                         "(as synthesis maps music)")
    ap.add_argument("--control-gain", type=float, default=RECIPE_GAIN,
                    help=f"control loop gain of the own takes (default {RECIPE_GAIN:g}, the shipped weights' recipe; "
                         f"synthesis runs {synth.CONTROL_GAIN:g})")
    ap.add_argument("--control-integral", type=float, default=RECIPE_INTEGRAL,
                    help=f"weight of the loop's leaky integral in the own takes (default {RECIPE_INTEGRAL:g}, the "
                         "shipped weights' recipe)")
    ap.add_argument("--teacher", help="weights file to distil from on the own takes (same normalisation)")
    ap.add_argument("--distill-weight", type=float, default=1.0,
                    help="x KL(teacher || model) over the own takes' free frames (with --teacher)")
    ap.add_argument("--foot-weight", type=float, default=0.0,
                    help="x the PFC of the own takes (foot_loss; 0: off, the shipped weights' recipe)")
    ap.add_argument("--foot-takes", choices=("all", "controlled"), default="all",
                    help="which own takes the foot term reads: all, or only those with the control on")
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
    if ck is not None and ck["args"].get("teacher") != a.teacher:
        log(f"the run distils from {ck['args'].get('teacher')}: continuing so, not from {a.teacher}")
        a.teacher, a.distill_weight = ck["args"].get("teacher"), ck["args"].get("distill_weight", 1.0)
    base_tensors, meta = wmod.load(a.weights)
    model = from_weights(base_tensors, meta).train()
    cfg = model.cfg
    opt = torch.optim.Adam(model.parameters(), lr=a.lr)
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
            "iterations": it, "wall_minutes": wall0 / 60.0, "level_sigma_s": run_args.get("level_sigma", LEVEL_SIGMA_S), "window": WINDOW,
            **{k: run_args.get(k, 0.0) for k in ("melody_weight", "lr", "own_batch", "random_share", "music_share",
                                                 "foot_weight")},
            "foot_takes": run_args.get("foot_takes", "all"),
            "teacher": os.path.basename(run_args["teacher"]) if run_args.get("teacher") else None,
            "distill_weight": run_args.get("distill_weight", 0.0) if run_args.get("teacher") else 0.0,
            "music_map": run_args.get("music_map", "linear"),
            "history_tail": hist[-5:]}
        if "finetune_control" in meta.get("training", {}):      # started from fine-tuned weights
            m2["training"]["finetune_control"]["previous"] = meta["training"]["finetune_control"]
        wmod.save(a.export, weights_tensors(model, base_tensors), m2)
        log(f"wrote {a.export} (iteration {it})")
        return
    stats = train_mod.stats_of_weights(meta)
    _, seqs, _ = data_mod.load_dataset(cfg.fps, log=lambda *_: None)
    seqs = [d for d in seqs if d["style"] in cfg.styles]
    if a.limit_seqs:
        seqs = [d for d in seqs if not d["valid"]][:a.limit_seqs] + [d for d in seqs if d["valid"]][:2]
    train_mod.prepare(seqs, cfg, stats)
    train = [d for d in seqs if not d["valid"]]
    teacher = load_teacher(a.teacher, stats["mean"], stats["std"]) if a.teacher else None
    if teacher is not None:
        log(f"distilling from {a.teacher} on the own takes (weight {a.distill_weight})")
    # own-take windows per style: (sequence index, start), half-overlapping, training split only
    cands = {st: [(i, s) for i, d in enumerate(seqs) if not d["valid"] and d["style"] == st
                  for s in range(0, len(d["x"]) - WINDOW, WINDOW // 2)] for st in cfg.styles}
    styles = [st for st in cfg.styles if cands[st]]
    songs = training_songs(seqs, cfg.fps) if a.music_share > 0 else []
    if a.music_share > 0:
        log(f"{len(songs)} training songs for music requests")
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
        t0 = time.time()
        control = bool(rng.random() >= a.random_share)
        with torch.no_grad():
            music = music_requests(rt, style, songs, len(ow), a.music_share, rng, a.music_map)
            X, C, E, req = own_takes(rt, seqs, ow, style, int(rng.integers(1 << 30)), control=control, music=music,
                                     gain=a.control_gain, integral=a.control_integral)
        t_own = time.time() - t0
        out = own_outputs(model, X, C)
        sample = own_sample(rt, out, E)
        l_mel, gap, ratio = melody_loss(rt, X, sample, req, style, a.level_sigma)
        loss = l_data + a.melody_weight * l_mel
        if teacher is not None:
            l_kl = own_distill_loss(*out, teacher, X, C, rt.seed_frames)
            loss = loss + a.distill_weight * l_kl
        foot = a.foot_weight > 0 and (control or a.foot_takes == "all")
        if foot:
            l_foot = foot_loss(rt, sample)
            loss = loss + a.foot_weight * l_foot
        for g in opt.param_groups:
            g["lr"] = a.lr * min(1.0, (it + 1) / 30.0)          # warm-up: Adam's moments start empty
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        it += 1
        row = {"iteration": it, "nll": parts["nll"], "bce": parts["bce"], "melody": float(l_mel.detach()),
               "level_ratio": ratio, "style": style, "control": control,
               "music_takes": sum(m is not None for m in music) if control else 0, "torch_numpy_gap": gap,
               "own_take_s": t_own, "minutes": (wall0 + time.time() - t_start) / 60.0}
        if teacher is not None:
            row["own_kl"] = float(l_kl.detach())
        if foot:
            row["own_pfc"] = float(l_foot.detach())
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
