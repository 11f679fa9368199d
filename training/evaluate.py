"""Evaluation of generated dance against real dance: the paper's metrics, the field's current ones,
and melody consistency, for TC-LSTM (the shipped numpy path), acLSTM (training/aclstm.py) and
TC-LSTM with the control switched off; real validation dances are the reference row.

Metrics (all on world joint positions of the dance skeleton, at the model rate, after the seed frames):
- FID (paper): Frechet distance between embeddings of a style classifier of our own (3 temporal
  convolutions + 1 BiLSTM, trained here on real training windows), generated vs real training windows.
- Diversity I/II/III (paper): mean pairwise distance of classifier embeddings between clips with
  different seed frames (I), same seed frames and different melody lines (II; in random mode: same
  seed frames, different takes), same seed frames and same melody line (III, multimodality).
- Rhythm hit rate (paper, after Lee et al. 2019): share of motion beats (local minima of the mean
  joint speed) within HIT_TOLERANCE_S of a music beat (librosa.beat.beat_track).
- FID_k / FID_g, Div_k / Div_g: Frechet distance and mean pairwise distance of kinetic and geometric
  features (our implementations after AIST++'s: per-joint horizontal/vertical kinetic energy and
  acceleration; Mueller-style boolean relations), normalised by the real features' statistics as
  Bailando does. Values do not compare across skeletons or datasets, only across rows here.
- BAS: Beat Alignment Score, Bailando's definition: mean over music beats of
  exp(-d^2 / (2 sigma^2)), d the distance to the nearest motion beat, sigma 3 frames at 60 fps.
- PFC: EDGE's physical foot contact score (x 10^4, as EDGE reports it).
- Foot skating: mean horizontal ankle speed while the foot is in contact (contacts from height + speed).
- Melody r: Pearson r between the requested and the produced dance melody line.

    python training/evaluate.py [--small] [--out runs/eval/results.json]

benchmarks/quality.py runs this and writes benchmarks/RESULTS.md with plots.
"""
import argparse
import contextlib
import dataclasses
import json
import os
import sys
import time

import numpy as np
import torch
import torch.nn as nn

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from training import data as data_mod  # noqa: E402
from training.kinematics import FOOT_JOINTS  # noqa: E402
from dance_synth_addon.core import features, melody, stage, synth  # noqa: E402
from dance_synth_addon.core.beatsync import motion_beats  # noqa: E402,F401 - Bailando's motion beats, one implementation
from dance_synth_addon.core.skeleton import fk, FEET, MELODY_JOINTS  # noqa: E402
from dance_synth_addon.core.seam import seam_ratio  # noqa: E402,F401 - the seam measure synthesis redraws by

HIT_TOLERANCE_S = 0.1        # rhythm hit rate: a motion beat within this of a music beat is a hit
BAS_SIGMA_S = 3.0 / 60.0     # Bailando: sigma = 3 frames at 60 fps


@dataclasses.dataclass
class EvalConfig:
    styles: tuple = ("waltz", "rumba", "chacha", "tango", "modern", "salsa")
    seconds: float = 10.0        # per generated clip, seed frames included
    seeds: int = 5               # seed-frame groups per style (paper: 5)
    takes: int = 3               # takes per seed (and per melody line)
    melodies: int = 2            # melody lines per seed in music-to-dance
    clf_window: int = 240        # frames per classifier window (8 s at 30 fps)
    clf_epochs: int = 12
    clf_batches: int = 60        # batches of 32 per epoch
    seed: int = 0


SMALL = EvalConfig(styles=("waltz", "salsa"), seconds=9.0, seeds=2, takes=2, clf_window=120, clf_epochs=3,
                   clf_batches=20)


# ------------------------------------------------------------------ features of a motion
def positions(skel, rot, root):
    return fk(skel, rot, root)[0]


def kinetic_features(pos, fps):
    """(T, J, 3) -> (3J,): per joint mean horizontal and vertical kinetic energy (unit mass, 0.5 v^2)
    and mean acceleration magnitude."""
    v = np.diff(pos, axis=0) * fps
    a = np.diff(v, axis=0) * fps
    kh = 0.5 * (v[..., 0] ** 2 + v[..., 2] ** 2).mean(0)
    kv = 0.5 * (v[..., 1] ** 2).mean(0)
    ae = np.linalg.norm(a, axis=-1).mean(0)
    return np.concatenate([kh, kv, ae])


KINETIC_WINDOW_S, KINETIC_HOP_S = 5.0, 1.0    # per-style FID_k: 5 s windows every 1 s


def kinetic_windows(pos, fps, window_s=KINETIC_WINDOW_S, hop_s=KINETIC_HOP_S):
    """(T, J, 3) -> [(3J,)]: kinetic_features of each window of window_s, every hop_s."""
    W, H = int(window_s * fps), int(hop_s * fps)
    return [kinetic_features(pos[a:a + W], fps) for a in range(0, len(pos) - W + 1, H)]


def dances_kinetic_windows(skel, dances, fps):
    """(N, 3J): the kinetic_windows of the dances (data dicts with "features"), pooled: a style's
    reference for FID_k."""
    return np.array([k for d in dances for k in kinetic_windows(decode_fk(skel, d["features"])[0], fps)])


def geometric_features(skel, pos):
    """(T, J, 3) -> (G,): fraction of frames for which each boolean pose relation holds (after
    Mueller et al.'s relational features: hands above head/shoulders, hands in front/behind, hands
    apart, feet apart, feet crossed, foot raised, knees and elbows bent)."""
    i = skel.index
    P = lambda n: pos[:, i[n]]  # noqa: E731
    up = np.array([0.0, 1.0, 0.0])
    hips_l, hips_r = P("LeftUpLeg"), P("RightUpLeg")
    lateral = hips_l - hips_r
    lateral[:, 1] = 0
    lateral /= np.linalg.norm(lateral, axis=-1, keepdims=True) + 1e-9
    fwd = np.cross(lateral, up)                                          # +Z facing when left = +X
    root = P("Hips")
    hb = np.linalg.norm(hips_l - hips_r, axis=-1).mean() + 1e-9           # body scale: hip width

    def angle(a, b, c):
        u, w = P(a) - P(b), P(c) - P(b)
        cosv = (u * w).sum(-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(w, axis=-1) + 1e-9)
        return np.degrees(np.arccos(np.clip(cosv, -1, 1)))

    rel = []
    for s in ("Left", "Right"):
        hand = P(s + "Hand")
        rel += [hand[:, 1] > P("Head")[:, 1], hand[:, 1] > P(s + "Arm")[:, 1],
                ((hand - root) * fwd).sum(-1) > hb, ((hand - root) * fwd).sum(-1) < -hb,
                angle(s + "Arm", s + "ForeArm", s + "Hand") < 120, angle(s + "UpLeg", s + "Leg", s + "Foot") < 150,
                P(s + "Foot")[:, 1] - np.minimum(P("LeftFoot")[:, 1], P("RightFoot")[:, 1]) > 0.5 * hb,
                ((P(s + "Foot") - root) * fwd).sum(-1) > hb]
    rel += [np.linalg.norm(P("LeftHand") - P("RightHand"), axis=-1) > 4 * hb,
            np.linalg.norm(P("LeftFoot") - P("RightFoot"), axis=-1) > 2.5 * hb,
            ((P("LeftFoot") - P("RightFoot")) * lateral).sum(-1) < 0,      # feet crossed
            root[:, 1] < 0.8 * np.median(root[:, 1])]                       # crouch relative to its own stance
    return np.stack(rel, axis=1).astype(np.float64).mean(0)


def melody_line(skel, pos, fps):
    return melody.dance_melody_line(pos, fps, skel.idx(MELODY_JOINTS))


def beat_align_score(motion_b, music_b, sigma=BAS_SIGMA_S):
    if len(music_b) == 0 or len(motion_b) == 0:
        return float("nan")
    d = np.abs(np.asarray(music_b)[:, None] - np.asarray(motion_b)[None]).min(1)
    return float(np.mean(np.exp(-d ** 2 / (2 * sigma ** 2))))


def rhythm_hit_rate(motion_b, music_b, tol=HIT_TOLERANCE_S):
    if len(music_b) == 0 or len(motion_b) == 0:
        return float("nan")
    d = np.abs(np.asarray(motion_b)[:, None] - np.asarray(music_b)[None]).min(1)
    return float(np.mean(d <= tol))


def pfc(skel, pos, fps):
    """EDGE's physical foot contact score for one clip (x 10^4). Y is up here."""
    dt = 1.0 / fps
    rv = np.diff(pos[:, 0], axis=0) / dt
    ra = np.diff(rv, axis=0) / dt
    ra[:, 1] = np.maximum(ra[:, 1], 0)
    ra = np.linalg.norm(ra, axis=-1)
    ra /= max(ra.max(), 1e-12)
    idx = skel.idx(FOOT_JOINTS)
    feet = pos[:, idx][:, :, [0, 2]]
    fv = np.linalg.norm(feet[2:] - feet[1:-1], axis=-1)
    left, right = np.minimum(fv[:, 0], fv[:, 1]), np.minimum(fv[:, 2], fv[:, 3])
    return float((left * right * ra).mean() * 1e4)


def foot_skating(skel, pos, fps):
    c = features.foot_contacts(skel, pos, fps)
    sp = []
    for k, name in enumerate(FEET):
        v = np.linalg.norm(np.diff(pos[:, skel.index[name], [0, 2]], axis=0), axis=-1) * fps
        m = c[1:, k] > 0.5
        if m.any():
            sp.append(v[m])
    return float(np.concatenate(sp).mean()) if sp else float("nan")


SKATE_H = 0.025             # foot skating counts a foot point lower than this (m) above the floor
TRAVEL_S = 30.0             # travel: the farthest from the start within this stretch


foot_points = data_mod.foot_points      # (T, 2, 3, 3): ankle, ball, tip per foot; one implementation


def skating(skel, pos, grot, fps):
    """Foot skating (m/s), as in the motion-synthesis literature: the horizontal speed of each foot
    point while it is within SKATE_H of the floor, weighted by 2 - 2^(h / SKATE_H), over all frames."""
    p = foot_points(skel, pos, grot)
    v = np.linalg.norm(np.diff(p[..., [0, 2]], axis=0), axis=-1) * fps
    h = p[1:, ..., 1]
    w = np.where(h < SKATE_H, 2.0 - np.power(2.0, np.clip(h, 0.0, None) / SKATE_H), 0.0)
    return float((v * w).mean())


def support_slide(skel, pos, grot, fps):
    """Mean horizontal speed (m/s) of the supporting foot's ball: per frame the foot whose lowest
    point is lower, whatever its height. Unlike skating() it also counts a foot that should be
    planted but hovers over SKATE_H (the foot lock keeps swinging toes 2.5 cm up)."""
    p = foot_points(skel, pos, grot)                     # (T, 2, 3, 3): ankle, ball, tip per foot
    v = np.linalg.norm(np.diff(p[:, :, 1, [0, 2]], axis=0), axis=-1) * fps     # (T-1, 2)
    low = p[1:, ..., 1].min(axis=2)                      # (T-1, 2)
    return float(np.take_along_axis(v, np.argmin(low, axis=1)[:, None], axis=1).mean())


lowest_foot = data_mod.lowest_foot_point     # (T,) per frame; the data's floor is where it sits


def travel(pos, fps):
    """Farthest horizontal distance of the hips from where a 30 s stretch starts (max over stretches)."""
    return stage.farthest(pos[:, 0, [0, 2]], fps, TRAVEL_S)


def stretch_travels(pos, fps):
    """travel() of each 30 s stretch (every 5 s) on its own: what one 30 s take is compared with
    (the max over a long dance's stretches is larger than a single stretch's)."""
    return stage.stretch_travels(pos[:, 0, [0, 2]], fps, TRAVEL_S)


def frechet(a, b):
    """Frechet distance between Gaussians fitted to rows of a and b."""
    from scipy import linalg
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if len(a) < 2 or len(b) < 2:
        return float("nan")   # no covariance from one clip
    mu1, mu2 = a.mean(0), b.mean(0)
    s1, s2 = np.atleast_2d(np.cov(a, rowvar=False)), np.atleast_2d(np.cov(b, rowvar=False))
    covmean = linalg.sqrtm(s1 @ s2).real   # few clips per style: singular covariances are expected
    return float(((mu1 - mu2) ** 2).sum() + np.trace(s1) + np.trace(s2) - 2 * np.trace(covmean))


def mean_pairwise(x, groups=None, same=None):
    """Mean Euclidean distance over pairs of rows; with groups, only pairs in the same group
    (same=True) or in different groups (same=False)."""
    x = np.asarray(x)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    iu = np.triu_indices(len(x), 1)
    m = np.ones(len(iu[0]), bool)
    if groups is not None:
        g = np.asarray(groups)
        eq = g[iu[0]] == g[iu[1]]
        m = eq if same else ~eq
    return float(d[iu][m].mean()) if m.any() else float("nan")


# ------------------------------------------------------------------ the style classifier (FID features)
class StyleClassifier(nn.Module):
    """3 temporal convolutions + 1 BiLSTM (the paper's FID feature extractor); the time-averaged
    BiLSTM output is the embedding."""

    def __init__(self, d_in, n_styles, ch=64, hidden=32):
        super().__init__()
        self.conv = nn.Sequential(nn.Conv1d(d_in, ch, 5, padding=2), nn.ReLU(),
                                  nn.Conv1d(ch, ch, 5, padding=2, stride=2), nn.ReLU(),
                                  nn.Conv1d(ch, ch, 5, padding=2, stride=2), nn.ReLU())
        self.lstm = nn.LSTM(ch, hidden, batch_first=True, bidirectional=True)
        self.fc = nn.Linear(2 * hidden, n_styles)

    def embed(self, x):                      # x (B, T, d_in)
        h = self.conv(x.transpose(1, 2)).transpose(1, 2)
        y, _ = self.lstm(h)
        return y.mean(1)

    def forward(self, x):
        return self.fc(self.embed(x))


def classifier_input(feats, skel):
    """Raw feature frames (T, D) -> what the classifier sees: root deltas/height, joint positions and
    velocities in the heading frame (no rotations: skeleton-agnostic body motion)."""
    lay = features.layout(len(skel.names))
    idx = np.r_[lay["root"][0]:lay["root"][1], lay["pos"][0]:lay["pos"][1], lay["vel"][0]:lay["vel"][1]]
    return feats[:, idx]


@contextlib.contextmanager
def one_thread():
    """torch on one thread for the block: with two, its sums split by how busy the machine is
    (the classifier trained beside another job came out another classifier: epoch-2 loss 0.155
    against 0.154, the pooled tables' salsa FID 22.5 against 44.9 on the same takes)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class Classifier:
    def __init__(self, net, mean, std):
        self.net, self.mean, self.std = net, mean, std

    def embed(self, clips):
        """[(T, d) classifier inputs] -> (N, 64) embeddings."""
        self.net.eval()
        with torch.no_grad(), one_thread():
            return np.concatenate([self.net.embed(torch.from_numpy(((c - self.mean) / self.std)[None].astype(np.float32))).numpy()
                                   for c in clips])

    def predict(self, clips):
        self.net.eval()
        with torch.no_grad(), one_thread():
            return np.array([int(self.net(torch.from_numpy(((c - self.mean) / self.std)[None].astype(np.float32))).argmax())
                             for c in clips])


def train_classifier(train_seqs, val_windows, styles, cfg, skel, log=print):
    """Style classifier on random windows of the training split (class-balanced); returns the
    Classifier and its accuracy on the validation windows [(style, input)]. One torch thread, so
    it is the same classifier however busy the machine is (one_thread)."""
    with one_thread():
        return _train_classifier(train_seqs, val_windows, styles, cfg, skel, log)


def _train_classifier(train_seqs, val_windows, styles, cfg, skel, log):
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)
    by_style = {s: [classifier_input(d["features"], skel) for d in train_seqs
                    if d["style"] == s and len(d["features"]) > cfg.clf_window] for s in styles}
    by_style = {s: v for s, v in by_style.items() if v}
    allx = np.concatenate([x for v in by_style.values() for x in v])
    mean, std = allx.mean(0), np.maximum(allx.std(0), 1e-2)
    net = StyleClassifier(allx.shape[1], len(styles))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, weight_decay=1e-4)
    W = cfg.clf_window
    present = list(by_style)
    for ep in range(cfg.clf_epochs):
        net.train()
        tot = 0.0
        for _ in range(cfg.clf_batches):
            xs, ys = [], []
            for _ in range(32):
                s = present[int(rng.integers(len(present)))]
                seq = by_style[s][int(rng.integers(len(by_style[s])))]
                o = int(rng.integers(0, len(seq) - W))
                xs.append((seq[o:o + W] - mean) / std)
                ys.append(styles.index(s))
            x = torch.from_numpy(np.stack(xs).astype(np.float32))
            loss = nn.functional.cross_entropy(net(x), torch.tensor(ys))
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += float(loss.detach()) / cfg.clf_batches
        log(f"classifier epoch {ep + 1}/{cfg.clf_epochs}: loss {tot:.3f}")
    clf = Classifier(net, mean, std)
    acc = float("nan")
    if val_windows:
        pred = clf.predict([w for _, w in val_windows])
        acc = float(np.mean(pred == np.array([styles.index(s) for s, _ in val_windows])))
    return clf, acc


# ------------------------------------------------------------------ clips
@dataclasses.dataclass
class Clip:
    method: str
    mode: str            # "random" or "music"
    style: str
    seed_group: int
    melody_id: int       # -1 in random mode
    feats: np.ndarray    # (T, D) raw feature frames (re-encoded from the final motion)
    pos: np.ndarray      # (T, J, 3) world positions
    requested: np.ndarray = None
    music_beats: np.ndarray = None   # seconds from clip start


def windows(seq_feats, W, step):
    return [seq_feats[o:o + W] for o in range(0, len(seq_feats) - W + 1, step)]


def load_songs(seqs, data_dir, fps):
    """Validation songs with audio + the example song, each decoded once.
    -> ([(name, music melody line, beat times s)], {Tang song id: beat times s})"""
    import librosa
    sr = 22050
    songs = data_mod.tang_songs(seqs, valid=True, sr=sr, data_dir=data_dir)
    example, _ = librosa.load(os.path.join(ROOT, "examples", "example_song.wav"), sr=sr, mono=True)
    out, by_song = [], {}
    for song, name, y in songs + [(None, "example_song", example)]:
        line = melody.music_melody_line(y, sr, fps)
        _, beats = librosa.beat.beat_track(y=y, sr=sr, units="time")
        out.append((name, line, np.asarray(beats)))
        if song is not None:
            by_song[song] = np.asarray(beats)
    return out, by_song


def make_clips(cfg, model, ac, seqs, songs, skel, log=print):
    """Generated clips for every method/mode/style, with seed frames from held-out dances."""
    fps = model.fps
    S = model.seed_frames
    T = int(round(cfg.seconds * fps))
    rng = np.random.default_rng(cfg.seed)
    clips = []
    for si, style in enumerate(cfg.styles):
        pool = data_mod.dances(seqs, style, valid=True) or \
               [d for d in seqs if d["style"] == style and not d["mirrored"]]    # tango: every dance, in order
        for g in range(cfg.seeds):
            d = pool[g % len(pool)]
            o = int(rng.integers(0, max(1, len(d["features"]) - S)))
            seed_feats = d["features"][o:o + S].astype(np.float64)
            if len(seed_feats) < S:
                continue
            runs = [("random", -1, None)]
            for m in range(cfg.melodies):
                k = (g * cfg.melodies + m) % len(songs)
                name, line, beats = songs[k]
                off = int(rng.integers(0, max(1, len(line) - T)))
                seg = line[off:off + T]
                if len(seg) < T:
                    seg = np.concatenate([seg, np.full(T - len(seg), seg[-1] if len(seg) else 0.0)])
                b = beats - off / fps
                runs.append(("music", k, (seg, b[(b >= 0) & (b < T / fps)])))
            for mode, mid, mel in runs:
                curve = None if mel is None else mel[0]
                # music: the shipped closed-loop control, and the paper's open-loop trend (gain 0)
                variants = [("ours, control off", None)] if mode == "random" else \
                    [("ours", None), ("ours, open loop", 0.0)]
                for method, gain in variants:
                    ms = synth.generate(style, cfg.seconds, seed=cfg.seed * 1000 + g * 10 + mid + 1, takes=cfg.takes,
                                        melody=curve, seed_motion=seed_feats, model=model, control_gain=gain,
                                        melody_source="music")
                    for mo in ms:
                        x = features.encode(skel, mo.local_rot, mo.root_pos, fps)
                        clips.append(Clip(method, mode, style, g, mid, x, positions(skel, mo.local_rot, mo.root_pos),
                                          mo.requested, None if mel is None else mel[1]))
                if mode == "music":   # the uncontrolled methods get the same song (for rhythm, melody r)
                    req = ms[0].requested
                    for src in [c for c in clips if c.style == style and c.seed_group == g and c.mode == "random"
                                and c.method in ("ours, control off", "aclstm")][:cfg.takes * 2]:
                        clips.append(dataclasses.replace(src, mode="music", melody_id=mid, requested=req,
                                                         music_beats=mel[1]))
                if mode == "random" and ac is not None:
                    for x in _aclstm_clips(ac, model, seed_feats, style, T, cfg.takes):
                        rot, root, _ = features.decode(skel, x)
                        clips.append(Clip("aclstm", "random", style, g, -1, features.encode(skel, rot, root, fps),
                                          positions(skel, rot, root)))
        log(f"generated {style}: {sum(c.style == style for c in clips)} clips")
    return clips


def _aclstm_clips(ac, model, seed_feats, style, T, takes):
    from training import aclstm
    net, acfg, ck = ac
    mean, std = np.asarray(ck["stats"]["mean"]), np.asarray(ck["stats"]["std"])
    x0 = ((seed_feats - mean) / std)[None].repeat(takes, 0)
    out = aclstm.synthesize(net, x0, list(acfg.styles).index(style), T, len(acfg.styles))
    return [o.astype(np.float64) * std + mean for o in out]


# ------------------------------------------------------------------ the evaluation
def evaluate(cfg, weights=None, aclstm_ckpt=None, data_dir=data_mod.DATA_DIR, log=print):
    t0 = time.time()
    model = synth.Model(weights) if weights else synth.load_model()
    skel, seqs, _ = data_mod.load_dataset(model.fps, data_dir, log=lambda *_: None)
    seqs = [d for d in seqs if d["style"] in cfg.styles]
    fps, S = model.fps, model.seed_frames
    W = int(round(cfg.seconds * fps)) - S      # frames scored per clip
    train = [d for d in seqs if not d["valid"]]
    val = [d for d in seqs if d["valid"] and not d["mirrored"]]
    val_windows = [(d["style"], classifier_input(w, skel)) for d in val for w in windows(d["features"], W, W)]
    clf, acc = train_classifier(train, val_windows, list(cfg.styles), dataclasses.replace(cfg, clf_window=min(cfg.clf_window, W)),
                                skel, log)
    log(f"classifier validation accuracy {acc:.3f} on {len(val_windows)} windows")
    ac = None
    if aclstm_ckpt and os.path.exists(aclstm_ckpt):
        from training import aclstm
        ac = aclstm.load(aclstm_ckpt)
    songs, beats_by_song = load_songs(seqs, data_dir, fps)
    clips = make_clips(cfg, model, ac, seqs, songs, skel, log)
    # real references: training windows (the distribution) and validation windows (a real "method")
    ref = {s: [w for d in train if d["style"] == s and not d["mirrored"] for w in windows(d["features"], W, W)]
           for s in cfg.styles}
    real_val = [Clip("real", "random", d["style"], i, -1, w, _pos_of(skel, w))
                for i, d in enumerate(val) for w in windows(d["features"], W, W)]
    real_val += noise_clips(skel, cfg, W, fps)
    ref_emb = {s: clf.embed([classifier_input(w, skel) for w in v]) for s, v in ref.items() if v}
    # embeddings in units of the real data's spread (as Bailando normalises its features), so
    # FID and diversity do not depend on how saturated the classifier is
    alle = np.concatenate(list(ref_emb.values()))
    ne = (alle.mean(0), alle.std(0) + 1e-6)
    ref_emb = {s: (e - ne[0]) / ne[1] for s, e in ref_emb.items()}
    ref_pos = {s: [_pos_of(skel, w) for w in v] for s, v in ref.items()}
    ref_k = {s: np.array([kinetic_features(p, fps) for p in v]) for s, v in ref_pos.items() if v}
    ref_g = {s: np.array([geometric_features(skel, p) for p in v]) for s, v in ref_pos.items() if v}
    allk, allg = np.concatenate(list(ref_k.values())), np.concatenate(list(ref_g.values()))
    # "all": every style pooled, against every style's reference windows (more clips, steadier FID)
    ref_emb["all"] = np.concatenate([ref_emb[st] for st in cfg.styles if st in ref_emb])
    ref_k["all"], ref_g["all"] = allk, allg
    nk = (allk.mean(0), allk.std(0) + 1e-9)
    ng = (allg.mean(0), allg.std(0) + 1e-9)

    def scored(c):
        """Drop the seed frames of generated clips (real windows have none)."""
        return (c.feats[S:], c.pos[S:]) if c.method != "real" else (c.feats, c.pos)

    rows = []
    groups = {}
    for c in clips + real_val:
        groups.setdefault((c.method, c.mode, c.style), []).append(c)
        groups.setdefault((c.method, c.mode, "all"), []).append(c)
    for (method, mode, style), cs in sorted(groups.items()):
        if style not in ref_emb:
            continue
        fs = [scored(c) for c in cs]
        emb = (clf.embed([classifier_input(f, skel) for f, _ in fs]) - ne[0]) / ne[1]
        kin = (np.array([kinetic_features(p, fps) for _, p in fs]) - nk[0]) / nk[1]
        geo = (np.array([geometric_features(skel, p) for _, p in fs]) - ng[0]) / ng[1]
        rk = (ref_k[style] - nk[0]) / nk[1]
        rg = (ref_g[style] - ng[0]) / ng[1]
        seedg = [f"{c.style}/{c.seed_group}" for c in cs]
        seed_mel = [f"{c.style}/{c.seed_group}/{c.melody_id}" for c in cs]
        row = {"method": method, "mode": mode, "style": style, "n": len(cs),
               "fid": frechet(emb, ref_emb[style]), "div1": mean_pairwise(emb, seedg, same=False),
               "fid_k": frechet(kin, rk), "fid_g": frechet(geo, rg),
               "div_k": mean_pairwise(kin), "div_g": mean_pairwise(geo),
               "pfc": float(np.mean([pfc(skel, p, fps) for _, p in fs])),
               "skate": float(np.nanmean([foot_skating(skel, p, fps) for _, p in fs]))}
        if method != "real":
            if mode == "random":
                row["div2"] = mean_pairwise(emb, seedg, same=True)
            elif method in ("ours", "ours, open loop"):
                # same seed, different melody: pairs within a seed group whose melody differs
                row["div2"] = _pairs_within(emb, seedg, seed_mel, differ=True)
                row["div3"] = _pairs_within(emb, seedg, seed_mel, differ=False)
        if mode == "music" and method != "real":
            hr, bas, mr = [], [], []
            for c, (_, p) in zip(cs, fs):
                mb = motion_beats(p, fps)
                beats = c.music_beats - S / fps
                beats = beats[beats >= 0]
                hr.append(rhythm_hit_rate(mb, beats))
                bas.append(beat_align_score(mb, beats))
                line = melody_line(skel, c.pos, fps)[S:]
                if c.requested is not None and np.std(c.requested[S:]) > 0 and np.std(line) > 0:
                    mr.append(np.corrcoef(c.requested[S:], line)[0, 1])
            row.update(hit_rate=float(np.nanmean(hr)), bas=float(np.nanmean(bas)), melody_r=float(np.mean(mr)) if mr else float("nan"))
        rows.append(row)
    rows += _real_rhythm_rows(skel, val, beats_by_song, fps)
    consistency = melody_consistency(cfg, model, seqs, songs)
    overall = _overall(rows)
    return {"config": dataclasses.asdict(cfg), "classifier_accuracy": acc, "val_windows": len(val_windows),
            "rows": rows, "overall": overall, "melody_consistency": consistency, "wall_seconds": time.time() - t0,
            "songs": [s[0] for s in songs], "has_aclstm": ac is not None,
            "clips": clips + real_val}


def noise_clips(skel, cfg, W, fps):
    """A sanity floor: smooth random joint rotations on the dance skeleton (not dance at all)."""
    from dance_synth_addon.core import quat
    rng = np.random.default_rng(cfg.seed + 99)
    out = []
    h = skel.rest_hips_height()
    for style in cfg.styles:
        for g in range(cfg.seeds * cfg.takes):
            rot = quat.exp(np.cumsum(rng.normal(0, 0.03, (W + 1, len(skel.names), 3)), axis=0))
            root = np.cumsum(rng.normal(0, 0.01, (W + 1, 3)), axis=0) + [0.0, h, 0.0]
            x = features.encode(skel, rot, root, fps)[1:]
            out.append(Clip("noise", "random", style, g, -1, x, _pos_of(skel, x)))
    return out


def melody_consistency(cfg, model, seqs, songs, gains=(None, 0.0)):
    """Pearson r of requested vs produced melody line for drawn shapes, music and held-out dances'
    own lines, per style, at the default control gain and open loop (gain 0).
    -> [{"kind", "curve", "style", "r": {gain label: mean r over takes}}]"""
    from dance_synth_addon.core import melody as M
    fps, T = model.fps, int(round(cfg.seconds * model.fps))
    curves = [("drawn", "ramp", np.linspace(0, 1, T)), ("drawn", "pulses", M.preset_curve("PULSES", T, fps, 60.0)),
              ("drawn", "steps", (np.floor(np.arange(T) / fps / 2.5) % 2).astype(float))]
    curves += [("music", name, line[:T]) for name, line, _ in songs if len(line) >= T]
    rows = []
    for style in cfg.styles:
        own = [("data", d["name"], d["melody"][:T].astype(np.float64)) for d in data_mod.dances(seqs, style, valid=True)
               if len(d["melody"]) >= T]
        for kind, name, curve in curves + own[:2]:
            r = {}
            for g in gains:
                ms = synth.generate(style, cfg.seconds, seed=cfg.seed + 7, takes=cfg.takes, melody=curve, model=model,
                                    control_gain=g, melody_source="music" if kind == "music" else "curve")
                r["default" if g is None else f"gain {g:g}"] = float(np.mean([m.info.get("melody_r", np.nan) for m in ms]))
            rows.append({"kind": kind, "curve": name, "style": style, "r": r})
    return rows


def decode_fk(skel, feats):
    """Feature frames (T, D) -> (joint positions (T, J, 3), world rotations (T, J, 4))."""
    rot, root, _ = features.decode(skel, np.asarray(feats, np.float64))
    return fk(skel, rot, root)


def _pos_of(skel, feats):
    return decode_fk(skel, feats)[0]


def _pairs_within(emb, seedg, key, differ):
    d = np.linalg.norm(emb[:, None] - emb[None], axis=-1)
    out = [d[i, j] for i in range(len(emb)) for j in range(i + 1, len(emb))
           if seedg[i] == seedg[j] and ((key[i] != key[j]) == differ)]
    return float(np.mean(out)) if out else float("nan")


def _real_rhythm_rows(skel, val, beats_by_song, fps):
    """Rhythm hit rate and BAS of the real validation dances that have their music."""
    rows = []
    for d in val:
        beats = beats_by_song.get(d["song"]) if d["source"] == "tang2018" else None
        if beats is None:
            continue
        p = _pos_of(skel, d["features"])
        mb = motion_beats(p, fps)
        beats = beats[beats < len(p) / fps]
        rows.append({"method": "real", "mode": "music", "style": d["style"], "n": 1, "name": d["name"],
                     "hit_rate": rhythm_hit_rate(mb, beats), "bas": beat_align_score(mb, beats)})
    return rows


def _overall(rows):
    """The pooled ("all" styles) rows, plus the real dances' rhythm scores averaged over dances."""
    res = [r for r in rows if r["style"] == "all"]
    rr = [r for r in rows if r["method"] == "real" and r["mode"] == "music"]
    if rr:
        res.append({"method": "real", "mode": "music", "style": "all", "n": len(rr),
                    "hit_rate": float(np.nanmean([r["hit_rate"] for r in rr])),
                    "bas": float(np.nanmean([r["bas"] for r in rr]))})
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--small", action="store_true", help="few styles and clips (CI)")
    ap.add_argument("--weights")
    ap.add_argument("--aclstm", default=os.path.join(ROOT, "training", "baselines", "aclstm.pt"))
    ap.add_argument("--out", default=os.path.join(ROOT, "runs", "eval", "results.json"))
    a = ap.parse_args(argv)
    res = evaluate(SMALL if a.small else EvalConfig(), a.weights, a.aclstm)
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    res.pop("clips")
    json.dump(res, open(a.out, "w"), indent=1, default=float)
    print(f"wrote {a.out} in {res['wall_seconds']:.0f} s")


if __name__ == "__main__":
    main()
