"""training/: loaders on small fixtures the tests write, bad-input errors, a smoke training run
whose loss falls, export -> load round trip, and DDP (torchrun, gloo) with a tiny config."""
import dataclasses
import gzip
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="training needs torch")
from conftest import ROOT  # noqa: E402
from dance_synth_addon.core import bvh, quat, synth, weights  # noqa: E402
from dance_synth_addon.core.errors import DataError  # noqa: E402
from dance_synth_addon.core.skeleton import Skeleton, fk  # noqa: E402
from training import data as D  # noqa: E402

SK = Skeleton.default()


def dance(T, seed):
    rng = np.random.default_rng(seed)
    J = len(SK.names)
    w = np.cumsum(rng.normal(0, 0.04, (T, J, 3)), axis=0) * 0.5
    w[:, 0] *= 0.3
    rot = quat.exp(w)
    rot[:, 0] = quat.mul(quat.from_yaw(np.linspace(0, 2, T)), rot[:, 0])
    root = np.column_stack([np.sin(np.arange(T) / 40), 0.95 + 0.02 * np.sin(np.arange(T) / 5), np.arange(T) / 200])
    return rot, root


def tang_points(rot, root):
    """The 23 Tang points from a dance-skeleton motion (side A = right, as in the real data)."""
    pos, grot = fk(SK, rot, root)
    i = SK.index
    P = lambda n: pos[:, i[n]]  # noqa: E731
    up = quat.rotate(grot[:, i["Head"]], np.broadcast_to([0, 0.12, 0], (len(pos), 3)))
    fwd = quat.rotate(grot[:, i["LeftHand"]], np.broadcast_to([0, 0, 0.05], (len(pos), 3)))
    fwd_r = quat.rotate(grot[:, i["RightHand"]], np.broadcast_to([0, 0, 0.05], (len(pos), 3)))
    pts = np.zeros((len(pos), 23, 3))
    pts[:, 0] = P("Head") + up
    pts[:, 1] = P("Head") + 0.5 * up
    pts[:, 2] = P("Spine")
    for base, side, extra_idx, extra in ((3, "Right", 22, fwd_r), (12, "Left", 21, fwd)):
        pts[:, base] = P(side + "Arm")
        pts[:, base + 1] = P(side + "ForeArm")
        pts[:, base + 2] = P(side + "Hand")
        pts[:, base + 3] = P(side + "Hand") + quat.rotate(grot[:, i[side + "Hand"]], np.broadcast_to(SK.tips[side + "Hand"], (len(pos), 3)))
        pts[:, extra_idx] = P(side + "Hand") + extra
    for base, side in ((7, "Right"), (16, "Left")):
        pts[:, base] = P(side + "UpLeg")
        pts[:, base + 1] = P(side + "Leg")
        pts[:, base + 2] = P(side + "Foot")
        pts[:, base + 3] = P(side + "Toe")
        pts[:, base + 4] = P(side + "Foot") + (P(side + "Toe") - P(side + "Foot")) * np.array([1, 0, -0.3])
    return pts


def write_tang(folder, T, seed):
    os.makedirs(folder)
    rot, root = dance(T, seed)
    pts = tang_points(rot, root) * 100.0
    center = pts[:, 2].copy()
    with gzip.open(os.path.join(folder, "skeletons.json.gz"), "wt") as f:
        json.dump({"length": T, "center": center.tolist(), "skeletons": (pts - center[:, None]).tolist()}, f)
    with open(os.path.join(folder, "config.json"), "w") as f:
        json.dump({"start_position": seed, "end_position": seed + T}, f)
    return rot, root


DAZ = [("hip", -1, [0, 0, 0]), ("abdomen", 0, [0, 0.1, 0]), ("chest", 1, [0, 0.15, 0]), ("neck", 2, [0, 0.2, 0]),
       ("head", 3, [0, 0.08, 0])]
for s, x in (("l", 1), ("r", -1)):
    n = len(DAZ)
    DAZ += [(f"{s}Collar", 2, [x * 0.03, 0.18, 0]), (f"{s}Shldr", n, [x * 0.15, 0, 0]), (f"{s}ForeArm", n + 1, [x * 0.28, 0, 0]),
            (f"{s}Hand", n + 2, [x * 0.25, 0, 0]), (f"{s}Mid1", n + 3, [x * 0.08, 0, 0]), (f"{s}Index1", n + 3, [x * 0.07, 0, 0.03]),
            (f"{s}Pinky1", n + 3, [x * 0.06, 0, -0.03])]
for s, x in (("l", 1), ("r", -1)):
    n = len(DAZ)
    DAZ += [(f"{s}Thigh", 0, [x * 0.09, -0.05, 0]), (f"{s}Shin", n, [0, -0.42, 0]), (f"{s}Foot", n + 1, [0, -0.4, 0])]


def write_daz_bvh(path, T, seed):
    sk = Skeleton([d[0] for d in DAZ], [d[1] for d in DAZ], [d[2] for d in DAZ],
                  {"head": [0, 0.1, 0], "lMid1": [0.03, 0, 0], "rMid1": [-0.03, 0, 0], "lIndex1": [0.03, 0, 0],
                   "rIndex1": [-0.03, 0, 0], "lPinky1": [0.03, 0, 0], "rPinky1": [-0.03, 0, 0],
                   "lFoot": [0, -0.05, 0.12], "rFoot": [0, -0.05, 0.12]})
    rng = np.random.default_rng(seed)
    w = np.cumsum(rng.normal(0, 0.03, (T, len(DAZ), 3)), axis=0) * 0.4
    root = np.column_stack([np.zeros(T), np.full(T, 0.88), np.arange(T) / 300])
    os.makedirs(os.path.dirname(path), exist_ok=True)
    bvh.write(path, sk, quat.exp(w), root, 120.0)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("data")
    write_tang(str(d / "tang2018" / "DANCE_W_1"), 400, 1)
    write_tang(str(d / "tang2018" / "DANCE_W_22"), 300, 2)   # a validation sequence
    write_tang(str(d / "tang2018" / "DANCE_C_2"), 300, 3)
    write_tang(str(d / "tang2018" / "DANCE_C_9"), 20, 4)     # too short: listed as skipped
    write_daz_bvh(str(d / "cmu_salsa" / "60" / "60_01_scaled.bvh"), 1200, 5)
    write_daz_bvh(str(d / "cmu_salsa" / "60" / "60_14_scaled.bvh"), 800, 6)
    return str(d)


def test_tang_loader_decides_sides_and_fk_reproduces_positions(data_dir):
    seq = D.read_tang(os.path.join(data_dir, "tang2018", "DANCE_W_1"))
    assert seq.style == "waltz" and seq.a_is_left is False
    m = D.to_skeleton(seq, SK, 30.0)
    print(f"Tang fixture FK error: {100 * m['fk_error_own_m']:.3f} cm on its own body")
    # not zero: Tang has no chest point, so the chest is interpolated between spine and neck
    assert m["fk_error_own_m"] < 0.02


def test_build_dataset_lists_skips_and_splits(data_dir):
    skel, seqs, summary = D.build_dataset(30.0, data_dir, log=lambda *_: None)
    names = {d["name"] for d in seqs}
    assert "DANCE_C_9" not in names and any("DANCE_C_9" in p for p, _ in summary["skipped"])
    assert {"60_01", "60_01~m", "DANCE_W_22"} <= names
    assert {d["name"] for d in seqs if d["valid"]} == {"DANCE_W_22", "DANCE_W_22~m", "60_14", "60_14~m"}
    salsa = [d for d in seqs if d["name"] == "60_01"][0]
    assert abs(len(salsa["features"]) - 300) <= 1        # 1200 frames at 120 fps -> 30 fps
    assert all(np.all(np.isfinite(d["features"])) for d in seqs)
    # the floor is where the soles are: the lowest foot point (toe tips included) sits on it
    from dance_synth_addon.core import features
    for d in seqs:
        rot, root, _ = features.decode(skel, np.asarray(d["features"], np.float64))
        low = D.lowest_foot_point(skel, *fk(skel, rot, root))
        assert abs(np.percentile(low, 10)) < 0.005, d["name"]


@pytest.mark.parametrize("content,msg", [
    ({"center": [[0, 0, 0]]}, "missing key 'skeletons'"),
    ({"skeletons": [[[0, 0, 0]] * 23], "center": [[0, float("nan"), 0]]}, "NaN"),
    ({"skeletons": [[[0, 0, 0]] * 22], "center": [[0, 0, 0]]}, "expected skeletons"),
])
def test_bad_tang_json(tmp_path, content, msg):
    f = tmp_path / "DANCE_W_5"
    f.mkdir()
    (f / "skeletons.json").write_text(json.dumps(content).replace("NaN", "NaN"))
    with pytest.raises(DataError, match=msg) as e:
        D.read_tang(str(f))
    assert "DANCE_W_5" in str(e.value)


def test_bad_bvh_names_file_and_line(tmp_path, data_dir):
    src = os.path.join(data_dir, "cmu_salsa", "60", "60_01_scaled.bvh")
    lines = open(src).read().splitlines()
    p = tmp_path / "60_02_scaled.bvh"
    p.write_text("\n".join(lines[:-5] + ["1 2 3"]))
    with pytest.raises(DataError, match=r"60_02_scaled\.bvh, line \d+"):
        D.read_source("salsa", str(p))


def test_smoke_training_loss_falls_export_and_load(tmp_path, data_dir):
    from training import export, train
    run = str(tmp_path / "run")
    hist = train.main(["--preset", "tiny", "--run-dir", run, "--data-dir", data_dir, "--epochs", "12"])
    first, last = hist[0]["train_nll"], hist[-1]["train_nll"]
    print(f"tiny training: train NLL {first:.3f} -> {last:.3f}, val {hist[-1]['val_nll']:.3f}")
    assert last < first - 0.05 and np.isfinite(hist[-1]["val_nll"])
    assert os.path.exists(os.path.join(run, "loss.csv")) and os.path.exists(os.path.join(run, "loss.png"))
    # resume continues from the checkpoint
    hist2 = train.main(["--preset", "tiny", "--run-dir", run, "--data-dir", data_dir, "--epochs", "13"])
    assert len(hist2) == 13 and hist2[:12] == hist
    out = str(tmp_path / "w.npz")
    export.export(os.path.join(run, "last.pt"), out, data_dir, log=lambda *_: None)
    model = synth.Model(out)
    assert model.styles == ["waltz", "rumba", "chacha", "tango", "modern", "salsa"]
    assert model.meta["training"]["epochs"] == 13
    m = synth.generate("salsa", 2.0, seed=1, model=model)[0]
    assert np.all(np.isfinite(m.local_rot)) and m.frames == 60


def test_ddp_torchrun_two_processes(tmp_path, data_dir):
    torchrun = shutil.which("torchrun", path=os.path.dirname(sys.executable))
    if torchrun is None:
        pytest.skip("torchrun not found beside the Python running the tests")
    run = str(tmp_path / "ddp")
    env = dict(os.environ, PYTHONPATH=ROOT, OMP_NUM_THREADS="1")
    r = subprocess.run([torchrun, "--standalone", "--nproc_per_node=2", os.path.join(ROOT, "training", "train.py"),
                        "--preset", "tiny", "--run-dir", run, "--data-dir", data_dir, "--epochs", "2"],
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    ck = torch.load(os.path.join(run, "last.pt"), weights_only=False)
    assert ck["epoch"] == 2 and len(ck["history"]) == 2


def _dead_units_teacher(tmp_path):
    """A random tiny model in which known units do nothing (dead) or are constant; -> tensors, meta,
    and the live index sets (p1, r, a, c) pruning must keep."""
    from conftest import tiny_weights
    from dance_synth_addon.core import weights as W
    t, meta = W.load(tiny_weights(str(tmp_path / "t.npz")))
    t = {k: v.copy() for k, v in t.items() if k not in ("seeds", "seed_styles")}
    nb = len(meta["config"]["dilations"])
    dead_p1, dead_r, dead_a, const_c = [12, 13, 14, 15], [0, 5, 9, 14], [3, 7, 11, 15], [2, 10, 11, 17, 20, 25, 30, 31]
    t["in2.weight"][:, dead_p1] = 0                     # nothing reads these first-layer channels
    for b in range(nb):
        p = f"blocks.{b}."
        t[p + "dil.weight"][:, dead_r] = 0              # no block reads these stream channels
        t[p + "res.weight"][:, dead_a] = 0              # these gates feed nothing
        t[p + "skip.weight"][:, dead_a] = 0
        t[p + "skip.weight"][const_c] = 0               # these code units are constant (0.1 per block)
        t[p + "skip.bias"][const_c] = 0.1
    live = lambda dead, n: [i for i in range(n) if i not in dead]  # noqa: E731
    return t, meta, (live(dead_p1, 16), live(dead_r, 16), [live(dead_a, 16)] * nb, live(const_c, 32))


def test_prune_drops_dead_and_constant_units_exactly(tmp_path):
    from training.experiments import prune
    from training.model import TCLSTM, from_weights
    t, meta, expect = _dead_units_teacher(tmp_path)
    teacher = from_weights(t, meta)
    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.normal(0, 1, (2, 60, teacher.feat_dim)).astype(np.float32))
    c = torch.from_numpy(rng.normal(0, 1, (2, 60, teacher.cond_dim)).astype(np.float32))
    act = prune.activations(teacher, [(x, c)])
    nb = len(teacher.blocks)
    # full width keeps every tensor as it is
    full = prune.prune_tensors(t, act, prune.choose(t, act, nb, 16, 32))
    assert all(np.array_equal(full[k], t[k]) for k in t)
    keep = prune.choose(t, act, nb, 12, 24)
    p1, r, a, cc = keep
    assert list(p1) == expect[0] and list(r) == expect[1] and list(cc) == expect[3]
    assert all(list(ab) == eb for ab, eb in zip(a, expect[2]))
    student = TCLSTM(dataclasses.replace(teacher.cfg, channels=12, code=24), teacher.feat_dim, teacher.cond_dim - 13)
    student.load_state_dict({k: torch.from_numpy(v) for k, v in prune.prune_tensors(t, act, keep).items()})
    with torch.no_grad():
        for got, want in zip(student.eval()(x, c)[:3], teacher(x, c)[:3]):
            np.testing.assert_allclose(got.numpy(), want.numpy(), atol=2e-5)
    # one live unit fewer changes the outputs: the check above can fail
    keep_less = prune.choose(t, act, nb, 12, 23)
    s2 = TCLSTM(dataclasses.replace(teacher.cfg, channels=12, code=23), teacher.feat_dim, teacher.cond_dim - 13)
    s2.load_state_dict({k: torch.from_numpy(v) for k, v in prune.prune_tensors(t, act, keep_less).items()})
    with torch.no_grad():
        assert np.abs(s2.eval()(x, c)[0].numpy() - teacher(x, c)[0].numpy()).max() > 1e-3


def test_distill_kl_is_the_gaussian_kl():
    from training.experiments.prune import distill_kl
    g = torch.Generator().manual_seed(0)
    mu, t_mu = torch.randn(2, 5, 7, generator=g), torch.randn(2, 5, 7, generator=g)
    ls, t_ls = torch.randn(2, 5, 7, generator=g) * 0.5, torch.randn(2, 5, 7, generator=g) * 0.5
    mask = torch.tensor([[1.0, 1, 0, 1, 1], [0, 1, 1, 1, 0]])
    ref = torch.distributions.kl_divergence(torch.distributions.Normal(t_mu, t_ls.exp()),
                                            torch.distributions.Normal(mu, ls.exp())).mean(-1)
    want = float((ref * mask).sum() / mask.sum())
    assert abs(float(distill_kl(mu, ls, t_mu, t_ls, mask)) - want) < 1e-5
    assert abs(float(distill_kl(t_mu, t_ls, t_mu, t_ls, mask))) < 1e-6


def test_prune_then_distil_trains_and_exports(tmp_path, data_dir):
    from training import export, train
    from training.experiments import prune
    run = str(tmp_path / "run")
    train.main(["--preset", "tiny", "--run-dir", run, "--data-dir", data_dir, "--epochs", "3"])
    src = str(tmp_path / "src.npz")
    export.export(os.path.join(run, "last.pt"), src, data_dir, log=lambda *_: None)
    small = str(tmp_path / "small")
    val_src, val_pruned = prune.main([src, "--run-dir", small, "--channels", "8", "--code", "16", "--epochs", "2",
                                      "--batches", "2", "--data-dir", data_dir])
    assert np.isfinite(val_src) and np.isfinite(val_pruned)
    with pytest.raises(SystemExit, match="exists"):        # never overwrites a run
        prune.main([src, "--run-dir", small, "--data-dir", data_dir, "--channels", "8", "--code", "16"])
    hist = prune.train_pruned(small, data_dir)
    assert len(hist) == 2 and all(np.isfinite(h["train_kl"]) and h["train_kl"] >= 0 for h in hist)
    out = str(tmp_path / "small.npz")
    export.export(os.path.join(small, "last.pt"), out, data_dir, log=lambda *_: None)
    model = synth.Model(out)
    assert model.cfg["channels"] == 8 and model.cfg["code"] == 16 and "teacher" not in model.cfg
    m = synth.generate("waltz", 1.0, seed=0, model=model)[0]
    assert np.all(np.isfinite(m.local_rot))


def test_prune_refit_reproduces_at_full_width_and_beats_the_selection(tmp_path):
    from training.experiments import prune
    from training.model import TCLSTM, from_weights
    from conftest import tiny_weights
    from dance_synth_addon.core import weights as W
    t, meta = W.load(tiny_weights(str(tmp_path / "t.npz"), seed=3))
    t = {k: v for k, v in t.items() if k not in ("seeds", "seed_styles")}
    teacher = from_weights(t, meta)
    rng = np.random.default_rng(1)
    mix = rng.normal(0, 1, (6, teacher.feat_dim))    # frames on a few directions, as motion is: redundant units
    batches = [(torch.from_numpy((rng.normal(0, 1, (4, 80, 6)) @ mix).astype(np.float32)),
                torch.from_numpy(rng.normal(0, 1, (4, 80, teacher.cond_dim)).astype(np.float32))) for _ in range(3)]
    act = prune.activations(teacher, batches)
    nb = len(teacher.blocks)
    n_styles = teacher.cond_dim - 13

    def outputs(tensors, ch, code):
        m = TCLSTM(dataclasses.replace(teacher.cfg, channels=ch, code=code), teacher.feat_dim, n_styles)
        m.load_state_dict({k: torch.from_numpy(v) for k, v in tensors.items()})
        with torch.no_grad():
            return np.concatenate([m.eval()(x, c)[0].numpy() for x, c in batches])

    with torch.no_grad():
        want = np.concatenate([teacher(x, c)[0].numpy() for x, c in batches])
    keep = prune.choose(t, act, nb, 16, 32)          # nothing dropped: the fit must find the same maps
    full = prune.refit(teacher, prune.prune_tensors(t, act, keep), keep, batches, ridge=1e-9)
    np.testing.assert_allclose(outputs(full, 16, 32), want, atol=1e-3)
    keep = prune.choose(t, act, nb, 10, 20)
    sel = prune.prune_tensors(t, act, keep)
    fit = prune.refit(teacher, sel, keep, batches)
    err_sel = np.sqrt(np.mean((outputs(sel, 10, 20) - want) ** 2))
    err_fit = np.sqrt(np.mean((outputs(fit, 10, 20) - want) ** 2))
    print(f"tiny model to 10 channels, code 20: RMS error of mu {err_sel:.4f} selected, {err_fit:.4f} refitted")
    assert err_fit < 0.9 * err_sel     # bundled weights to 96 channels / code 256: validation NLL +1.28 -> -0.01


def test_torch_foot_positions_and_pfc_match_numpy_decode_fk_and_evaluate():
    """training/kinematics (the fine-tuner's foot-contact term) against features.decode + skeleton.fk
    and evaluate.pfc, on smooth random feature frames; its gradient is finite."""
    from dance_synth_addon.core import features
    from training import evaluate, kinematics
    skel = Skeleton.default()
    lay = features.layout(len(skel.names))
    rng = np.random.default_rng(4)
    B, T, fps = 2, 90, 30.0
    x = np.zeros((B, T, lay["size"]))
    walk = np.cumsum(rng.normal(0, 1, (B, T, lay["size"])), axis=1)
    x[..., lay["root"][0]] = 0.02 * np.sin(walk[..., 0] / 4)                 # heading change, rad/frame
    x[..., lay["root"][0] + 1:lay["root"][0] + 3] = 0.01 * np.sin(walk[..., 1:3] / 3)   # steps, m/frame
    x[..., lay["root"][0] + 3] = 0.9 + 0.05 * np.sin(walk[..., 3] / 5)       # root height
    r0, r1 = lay["rot"]
    x[..., r0:r1] = 0.4 * np.sin(walk[..., r0:r1] / 6)
    xt = torch.tensor(x, requires_grad=True)
    feet, root = kinematics.foot_positions(skel, xt)
    got = kinematics.pfc(feet, root, fps)
    idx = skel.idx(kinematics.FOOT_JOINTS)
    for b in range(B):
        rot, root_np, _ = features.decode(skel, x[b])
        pos, _ = fk(skel, rot, root_np)
        np.testing.assert_allclose(feet[b].detach().numpy(), pos[:, idx], atol=1e-9)
        np.testing.assert_allclose(root[b].detach().numpy(), root_np, atol=1e-9)
        want = evaluate.pfc(skel, pos, fps)
        assert want > 0.1 and abs(float(got[b].detach()) - want) < 1e-4 * want
    got.sum().backward()
    assert torch.isfinite(xt.grad).all() and float(xt.grad[..., r0:r1].abs().sum()) > 0


def test_torch_kinetic_features_match_evaluate_on_all_joints():
    """training/kinematics' joint positions and kinetic features (the fine-tune's kinetic term) against
    features.decode + skeleton.fk and evaluate.kinetic_features, every joint; gradient finite."""
    from dance_synth_addon.core import features
    from training import evaluate, kinematics
    skel = Skeleton.default()
    lay = features.layout(len(skel.names))
    rng = np.random.default_rng(5)
    B, T, fps = 2, 75, 30.0
    walk = np.cumsum(rng.normal(0, 1, (B, T, lay["size"])), axis=1)
    x = 0.4 * np.sin(walk / 6)
    x[..., lay["root"][0]] = 0.03 * np.sin(walk[..., 0] / 4)
    x[..., lay["root"][0] + 1:lay["root"][0] + 3] = 0.02 * np.sin(walk[..., 1:3] / 3)
    x[..., lay["root"][0] + 3] = 0.9 + 0.05 * np.sin(walk[..., 3] / 5)
    xt = torch.tensor(x, requires_grad=True)
    pos_t, _ = kinematics.joint_positions(skel, xt)
    got = kinematics.kinetic_features(pos_t, fps)
    for b in range(B):
        rot, root_np, _ = features.decode(skel, x[b])
        pos, _ = fk(skel, rot, root_np)
        np.testing.assert_allclose(pos_t[b].detach().numpy(), pos, atol=1e-9)
        np.testing.assert_allclose(got[b].detach().numpy(), evaluate.kinetic_features(pos, fps), rtol=1e-6)
    torch.log(got).sum().backward()
    assert torch.isfinite(xt.grad).all() and float(xt.grad.abs().sum()) > 0


def test_style_columns_only_trains_one_style_and_leaves_the_others_bit_exact(tmp_path):
    """finetune_control --style-columns-only: after optimizer steps on a loss over both styles, the
    other style's outputs are identical, the trained style's moved, and only its columns changed."""
    from conftest import tiny_weights
    from dance_synth_addon.core import weights as W
    from training import finetune_control as FT
    from training.model import from_weights
    tensors, meta = W.load(tiny_weights(str(tmp_path / "w.npz")))
    model = from_weights(tensors, meta).train()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    cols = FT.style_columns_only(model, meta, ["salsa"])
    chans = W.control_channels(meta["config"], meta["styles"])
    assert [chans[c] for c in cols] == ["style_salsa"]
    rng = np.random.default_rng(0)
    x = torch.tensor(rng.normal(0, 1, (2, 20, model.feat_dim)), dtype=torch.float32)
    c = torch.zeros(2, 20, model.cond_dim)
    c[0, :, chans.index("style_waltz")] = 1.0
    c[1, :, chans.index("style_salsa")] = 1.0
    c[:, :, :12] = torch.tensor(rng.normal(0, 1, (2, 20, 12)), dtype=torch.float32)
    with torch.no_grad():
        mu0 = model(x, c)[0]
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    for _ in range(3):
        opt.zero_grad()
        mu, ls, lg, _ = model(x, c)
        (mu.square().mean() + ls.mean() + lg.mean()).backward()
        opt.step()
    with torch.no_grad():
        mu1 = model(x, c)[0]
    assert torch.equal(mu1[0], mu0[0])                       # waltz: bit for bit
    assert float((mu1[1] - mu0[1]).abs().max()) > 1e-4       # salsa moved
    for k, v in model.state_dict().items():
        if k.endswith("cond.weight"):
            keep = [j for j in range(model.cond_dim) if j not in cols]
            assert torch.equal(v[:, keep], before[k][:, keep]) and not torch.equal(v[:, cols], before[k][:, cols])
        else:
            assert torch.equal(v, before[k]), k


def test_keep_moving_takes_the_stillest_level_that_is_ten_percent_nearer():
    from training import calibrate
    grid = (-1.2, -0.9)
    assert calibrate.choose_level({None: 2.0, -1.2: 2.0, -0.9: 1.7}, grid) == -0.9   # -1.2 never joined
    assert calibrate.choose_level({None: 2.0, -1.2: 1.8, -0.9: 1.2}, grid) == -1.2   # the fewest joins that do it
    assert calibrate.choose_level({None: 2.0, -1.2: 1.85, -0.9: 1.9}, grid) is None  # 5-7 % nearer: as sampled
    assert calibrate.choose_level({None: 2.0, -1.2: 1.9, -0.9: 1.8}, grid) == -0.9   # exactly 10 % passes


def test_calibrate_writes_stage_radii_jitter_shares_steps_and_pins_the_runtime_reads(tmp_path, data_dir):
    from conftest import tiny_weights
    from training import calibrate
    path = tiny_weights(str(tmp_path / "w.npz"))
    before = synth.Model(path).seeds.copy()
    radii, shares = calibrate.main([path, "--data-dir", data_dir, "--seed-candidates", "10", "--screen-seconds", "4",
                                    "--pin-seconds", "6"])
    assert set(radii) == set(shares) == {"waltz", "salsa"}       # the styles with training dances here
    model = synth.Model(path)
    assert set(model.pin_strength) == {"waltz", "salsa"} and set(model.pin_strength.values()) <= set(calibrate.PIN_GRID)
    assert synth.generate("waltz", 5.0, seed=1, model=model)[0].info["pin_strength"] == model.pin_strength["waltz"]
    assert model.stage_radius == radii and all(0.1 <= r <= 100 for r in radii.values())
    assert model.jitter_share == shares and all(0.0 <= v <= 1.0 for v in shares.values())
    assert set(model.step_interval) == {"waltz", "salsa"} and all(0.3 < v < 2.0 for v in model.step_interval.values())
    m = synth.generate("salsa", 5.0, seed=1, model=model)[0]
    assert np.isfinite(m.root_pos).all() and "jitter_sigma" in m.info
    assert set(model.still_z) <= {"waltz", "salsa"} and set(model.still_z.values()) <= set(calibrate.KEEP_MOVING_Z)
    assert set(model.reread_temperature) <= {"waltz", "salsa"} \
        and set(model.reread_temperature.values()) <= set(calibrate.REREAD_GRID)
    # seed clips re-chosen from the training windows: 8 per style, real frames of the data
    assert model.seeds.shape == (16,) + before.shape[1:] and not np.array_equal(model.seeds[:len(before)], before)


def test_calibrate_stage_only_rewrites_the_radii_and_keeps_the_rest(tmp_path, data_dir):
    from conftest import tiny_weights
    from training import calibrate
    path = tiny_weights(str(tmp_path / "w.npz"))
    t0, m0 = weights.load(path)
    radii = calibrate.main([path, "--data-dir", data_dir, "--stage-only"])
    skel, seqs, _ = D.load_dataset(m0["fps"], data_dir, log=lambda *_: None)
    assert radii == calibrate.stage_radii(skel, seqs, m0["styles"], m0["fps"]) and set(radii) == {"waltz", "salsa"}
    t1, m1 = weights.load(path)
    assert m1["sampling"] == dict(m0.get("sampling", {}), stage_radius=radii)
    assert {k: v for k, v in m1.items() if k != "sampling"} == {k: v for k, v in m0.items() if k != "sampling"}
    assert set(t1) == set(t0) and all(np.array_equal(t0[k], t1[k]) for k in t0)


def test_pin_strength_is_the_nearest_that_slides_no_more_than_real_and_clearly_helps():
    from training import calibrate
    assert calibrate.choose_pin({0.5: (16.4, 0.4), 0.7: (16.9, 0.3), 1.0: (19.9, 0.2)}) == 0.5
    assert calibrate.choose_pin({0.5: (10.0, 1.2), 0.7: (16.9, 0.9), 1.0: (19.9, 0.6)}) == 0.7   # 0.5 slides too much
    assert calibrate.choose_pin({0.5: (18.0, 0.4), 1.0: (19.0, 0.2)}) == 1.0                      # 5 % nearer: not enough
    assert calibrate.choose_pin({0.5: (1.0, 2.0), 1.0: (19.0, 1.5)}) == 1.0                       # nothing slides as little


def test_seed_screen_judges_fresh_takes_from_the_clip_and_restores_the_model(tmp_path):
    """calibrate._worst_seam runs fresh takes (the clip hidden before them) with the candidate as the
    style's only clip, and gives the model its own clips back, also when a take fails."""
    from conftest import tiny_weights
    from training import calibrate
    model = synth.Model(tiny_weights(str(tmp_path / "w.npz")))
    seeds, ids = model.seeds, model.seed_styles
    clip = (model.seeds[0] * 0.5).astype(np.float32)             # not one of the model's clips
    seen = []
    orig = synth.generate

    def spy(style, seconds, **kw):
        seen.append((kw.get("seed_motion"), np.array(model.seed_clips(style))))
        return orig(style, seconds, **kw)
    d = {"melody": np.linspace(1.0, 2.0, 400)}
    synth.generate = spy
    try:
        worst = calibrate._worst_seam(model, "salsa", clip, d, 0, 0, 2.0)
    finally:
        synth.generate = orig
    assert np.isfinite(worst) and len(seen) == 2 * calibrate.SCREEN_TAKES
    assert all(sm is None and np.array_equal(clips, clip[None]) for sm, clips in seen)
    assert model.seeds is seeds and model.seed_styles is ids
    with pytest.raises(Exception):
        calibrate._worst_seam(model, "salsa", clip, d, 0, 0, -1.0)   # a failing take ...
    assert model.seeds is seeds and model.seed_styles is ids         # ... leaves the clips in place


def test_resample_folds_no_marker_noise_into_the_model_band():
    """120 fps -> 30 fps: a 3 Hz step rhythm passes, 40 Hz marker noise does not come back as a
    10 Hz wobble (taken every 4th frame it would, at full size); agrees with scipy's polyphase
    resampler (an independent anti-aliased decimation) in band."""
    from scipy.signal import resample_poly
    fps_in, T = 120.0, 1200
    t = np.arange(T) / fps_in
    slow = np.sin(2 * np.pi * 3.0 * t)
    noise = 0.2 * np.sin(2 * np.pi * 40.0 * t + 0.3)
    lm = {"Hips": np.stack([slow + noise, np.zeros(T), slow], axis=1)}
    out = D.resample(lm, fps_in, 30.0)["Hips"]
    t30 = np.arange(len(out)) / 30.0
    inner = slice(15, -15)                                     # away from the filter's edges
    resid = out[inner, 0] - np.sin(2 * np.pi * 3.0 * t30[inner])
    assert np.abs(resid).max() < 0.01                          # 40 Hz gone, 3 Hz kept to 1 %
    ref = resample_poly(lm["Hips"][:, 0], 1, 4)[:len(out)]
    assert np.abs(out[inner, 0] - ref[inner]).max() < 0.02
    plain = lm["Hips"][::4, 0]                                 # decimation without a low-pass
    assert np.abs(plain[inner] - np.sin(2 * np.pi * 3.0 * t30[inner])).max() > 0.15
    # the same rate, or more frames: untouched / plain interpolation
    assert D.resample(lm, 30.0, 30.0) is lm
    up = D.resample({"Hips": out}, 30.0, 60.0)["Hips"]
    np.testing.assert_allclose(up[::2], out[:len(up[::2])], atol=1e-12)


def test_beat_phase_input_grows_a_checkpoint_exactly_and_reaches_the_runtime(tmp_path, data_dir):
    """--beat-phase on a run without it: the new control inputs start at zero weight (the model is
    unchanged until it trains), training goes on, and the exported weights list and take the phase."""
    import torch
    from training import export, train
    from training.config import Config
    from training.model import TCLSTM
    from dance_synth_addon.core import beatsync, sampling
    run = str(tmp_path / "run")
    train.main(["--preset", "tiny", "--run-dir", run, "--data-dir", data_dir, "--epochs", "2"])
    ck = torch.load(os.path.join(run, "last.pt"), map_location="cpu", weights_only=False)
    cfg = Config.from_dict(dict(ck["config"], beat_phase=True))
    old, new = TCLSTM(Config.from_dict(ck["config"]), ck["feature_dim"], 6), TCLSTM(cfg, ck["feature_dim"], 6)
    old.load_state_dict(ck["model"])
    train.restore(ck, new, torch.optim.RMSprop(new.parameters(), lr=1e-3))
    x = torch.randn(2, 20, ck["feature_dim"])
    c = torch.randn(2, 20, old.cond_dim)
    ph = torch.randn(2, 20, 2)
    with torch.no_grad():
        assert torch.equal(old(x, c)[0], new(x, torch.cat([c, ph], -1))[0])
    hist = train.main(["--preset", "tiny", "--run-dir", run, "--data-dir", data_dir, "--epochs", "3", "--beat-phase",
                       "--phase-warmup", "1"])
    assert len(hist) == 3 and np.isfinite(hist[-1]["val_nll"])
    grown = torch.load(os.path.join(run, "last.pt"), map_location="cpu", weights_only=False)
    assert grown["config"]["beat_phase"] and float(grown["model"]["blocks.0.cond.weight"][:, -2:].abs().max()) > 0
    # the warm-up epoch trained the new inputs alone: everything else is as the checkpoint left it
    for k, v in ck["model"].items():
        w = grown["model"][k]
        assert torch.equal(w[:, :v.shape[1]] if k.endswith("cond.weight") else w, v), k
    out = str(tmp_path / "w.npz")
    export.export(os.path.join(run, "last.pt"), out, data_dir, log=lambda *_: None)
    model = synth.Model(out)
    assert model.beat_phase and model.meta["control_channels"][-2:] == ["beat_sin", "beat_cos"]
    T = 90
    target = np.full(T, float(model.melody_stats["salsa"]["mean"]))
    runs = []
    for phase in (None, beatsync.phase_channels(np.arange(0, 3, 0.5), T, model.fps)):
        X = np.zeros((1, T, model.D), np.float32)
        X[0, :model.seed_frames] = (model.seed_clips("salsa")[0] - model.mean) / model.std
        sampling.run(sampling.sample_frames(model, "salsa", X, [target], [np.random.default_rng(0)],
                                            sampling.Settings(), phases=None if phase is None else [phase]))
        runs.append(X)
    assert np.array_equal(runs[0][0, :model.seed_frames], runs[1][0, :model.seed_frames])
    assert not np.allclose(runs[0], runs[1])
    m = synth.generate("salsa", 3.0, seed=1, model=model, melody=np.linspace(0, 1, 90), melody_source="music",
                       beats=np.arange(0.2, 3.0, 0.5), beat_sync=1.0)[0]
    assert np.all(np.isfinite(m.local_rot))


def test_a_take_that_swings_in_from_another_pose_starts_where_the_dance_does():
    """Arms swinging in over the first frames at several times the take's usual speed are cut
    (to where it first slows to its median); a take that opens dancing, even fast, is kept whole."""
    fps, T = 120.0, 1200
    t = np.arange(T) / fps
    hand = np.stack([0.3 * np.sin(2 * np.pi * 1.0 * t), 1.2 + 0.1 * np.sin(2 * np.pi * 2.0 * t), np.zeros(T)], axis=1)
    lm = {"Hips": np.stack([0.2 * np.sin(t), np.full(T, 0.9), np.zeros(T)], axis=1), "LeftHand": hand.copy()}
    assert D.trim_glitched_start(lm, fps) is lm                     # a dance from its first frame
    swung = {k: v.copy() for k, v in lm.items()}
    swung["LeftHand"][:4] += np.linspace(0.5, 0.0, 5)[:4, None] * np.array([0.0, 1.0, 0.0])   # 15 m/s down
    out = D.trim_glitched_start(swung, fps)
    n = len(out["Hips"])
    assert T - 30 <= n <= T - 4 and all(len(v) == n for v in out.values())
    v = np.linalg.norm(np.diff(out["LeftHand"], axis=0), axis=-1) * fps
    assert v[0] < 2.0 * np.median(v)
    fast = {k: v * 1.0 for k, v in lm.items()}                      # fast all through: not a glitch
    fast["LeftHand"] = hand * 8.0
    assert D.trim_glitched_start(fast, fps) is fast


@pytest.mark.skipif(not os.path.isdir(D.DATA_DIR), reason=f"training data not found at {D.DATA_DIR}")
def test_the_real_takes_lose_only_the_salsa_swing_in():
    """On the data as shipped: every CMU salsa take loses its swing-in (4 frames at 120 fps in
    21 of 22, 22 in one whose arms settle slower); no Tang or CMU modern take loses any."""
    cuts = {}
    for kind, path in D.list_sources():
        s = D.read_source(kind, path)
        n0 = len(s.landmarks["Hips"])
        cuts.setdefault(kind, []).append(n0 - len(D.trim_glitched_start(s.landmarks, s.fps)["Hips"]))
    assert len(cuts["salsa"]) >= 20 and all(3 <= c <= D.GLITCH_MAX_S * 120 for c in cuts["salsa"])
    assert np.median(cuts["salsa"]) == 4
    assert not any(cuts["tang"]) and not any(cuts["modern"])


def test_toes_of_a_rig_without_toe_joints_turn_smoothly_through_a_pointed_foot():
    """A foot pitching from level through vertical and a little past it (its level part crossing
    zero): the toe stays level while the foot is under 60 degrees and never jumps between frames;
    level toes alone flip by 180 degrees within two frames where the foot passes vertical."""
    a = np.radians(np.linspace(0.0, 100.0, 101))                     # pitch down past vertical
    foot = 0.1 * np.stack([np.full_like(a, 1e-4), -np.sin(a), np.cos(a)], axis=1)
    d = D.toe_direction(foot)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-9)
    flat = np.degrees(a) < 59.0
    np.testing.assert_allclose(d[flat], np.broadcast_to([0.0, 0.0, 1.0], d[flat].shape), atol=2e-3)
    turn = np.degrees(np.arccos(np.clip(np.sum(d[1:] * d[:-1], axis=1), -1.0, 1.0)))
    assert turn.max() < 10.0
    level = foot * np.array([1.0, 0.0, 1.0])
    level /= np.linalg.norm(level, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip(np.sum(level[1:] * level[:-1], axis=1), -1, 1))).max() > 60.0
    assert level[0] @ level[-1] < -0.99
