"""training/evaluate.py: each metric on inputs with a known answer, and the small evaluation mode
end to end (the CI mode of benchmarks/quality.py): metrics finite, real beats noise."""
import os

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="evaluation runs on the training side (torch)")
pytest.importorskip("scipy", reason="FID uses scipy.linalg.sqrtm")
from training import evaluate as E  # noqa: E402
from training import data as data_mod  # noqa: E402
from dance_synth_addon.core.skeleton import Skeleton  # noqa: E402


def test_frechet_distance_known_values():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(400, 5))
    assert abs(E.frechet(a, a)) < 1e-6
    shift = np.array([1.0, -2.0, 0.5, 0.0, 3.0])
    assert np.isclose(E.frechet(a, a + shift), (shift ** 2).sum(), rtol=1e-6)
    # scaled copy: covariance 4 S, so the trace term is tr(S) + 4 tr(S) - 2 * 2 tr(S) = tr(S)
    s = np.cov(a, rowvar=False)
    assert np.isclose(E.frechet(a, 2 * a), np.trace(s) + ((a.mean(0)) ** 2).sum(), rtol=1e-5)


def test_beat_scores():
    music = np.array([1.0, 2.0, 3.0, 4.0])
    assert E.beat_align_score(music, music) == pytest.approx(1.0)
    assert E.beat_align_score(music + E.BAS_SIGMA_S, music) == pytest.approx(np.exp(-0.5))
    assert E.rhythm_hit_rate(music + 0.05, music) == 1.0
    assert E.rhythm_hit_rate(np.array([1.0, 1.5, 2.0, 2.5]), music) == 0.5
    assert np.isnan(E.rhythm_hit_rate(np.array([]), music))


def test_motion_beats_at_speed_minima():
    """A hand swinging with speed minima every 0.5 s gives motion beats there."""
    fps = 30.0
    skel = Skeleton.default()
    t = np.arange(int(4 * fps)) / fps
    rest = skel.rest_positions() + [0, 0.9, 0]
    pos = np.repeat(rest[None], len(t), 0)
    pos[:, :, 0] += 0.3 * np.sin(2 * np.pi * t)[:, None]  # speed is lowest at the turning points
    beats = E.motion_beats(pos, fps)
    want = np.arange(0.25, 4.0, 0.5)
    d = np.abs(beats[:, None] - want[None]).min(1)
    assert len(beats) >= len(want) - 1 and d.max() <= 1.5 / fps


def test_pfc_and_foot_skating():
    fps = 30.0
    skel = Skeleton.default()
    rest = skel.rest_positions() + [0, skel.rest_hips_height(), 0]
    T = 60
    still = np.repeat(rest[None], T, 0)
    assert E.pfc(skel, still, fps) == 0.0
    assert E.foot_skating(skel, still, fps) == 0.0
    slide = still.copy()
    slide[:, :, 2] += np.arange(T)[:, None] * (0.3 / fps)       # the whole body glides at 0.3 m/s
    assert E.foot_skating(skel, slide, fps) == pytest.approx(0.3, rel=1e-6)


def test_support_slide_counts_a_gliding_foot_at_any_height():
    """Rest pose gliding at 0.3 m/s: on the floor both measures see it; 5 cm up only the support
    foot's slide does (skating stops at 2.5 cm); standing still, neither."""
    from dance_synth_addon.core import quat
    from dance_synth_addon.core.skeleton import fk
    fps, T = 30.0, 60
    skel = Skeleton.default()
    rot = quat.identity((T, len(skel.names)))
    for lift, skate in ((0.0, True), (0.05, False)):
        root = np.zeros((T, 3))
        root[:, 1] = skel.rest_hips_height() + lift
        pos, grot = fk(skel, rot, root)
        assert E.support_slide(skel, pos, grot, fps) == 0.0
        root[:, 2] = np.arange(T) * (0.3 / fps)
        pos, grot = fk(skel, rot, root)
        assert E.support_slide(skel, pos, grot, fps) == pytest.approx(0.3, rel=1e-6)
        assert (E.skating(skel, pos, grot, fps) > 0.1) == skate


def test_mean_pairwise_groups():
    x = np.array([[0.0], [1.0], [10.0], [12.0]])
    g = [0, 0, 1, 1]
    assert E.mean_pairwise(x, g, same=True) == pytest.approx(1.5)
    assert E.mean_pairwise(x, g, same=False) == pytest.approx((10 + 12 + 9 + 11) / 4)


def test_kinetic_and_geometric_features_shapes():
    skel = Skeleton.default()
    rng = np.random.default_rng(1)
    pos = skel.rest_positions()[None] + [0, 0.9, 0] + rng.normal(0, 0.01, (50, len(skel.names), 3))
    k = E.kinetic_features(pos, 30.0)
    g = E.geometric_features(skel, pos)
    assert k.shape == (3 * len(skel.names),) and np.all(np.isfinite(k))
    assert g.ndim == 1 and np.all((g >= 0) & (g <= 1))


@pytest.mark.skipif(not os.path.isdir(data_mod.DATA_DIR), reason=f"training data not found at {data_mod.DATA_DIR}")
def test_small_evaluation_real_beats_noise():
    res = E.evaluate(E.SMALL, aclstm_ckpt=None, log=lambda *_: None)
    assert res["classifier_accuracy"] > 1.0 / len(E.SMALL.styles)
    rows = [r for r in res["rows"] if "fid" in r]
    for r in rows:
        for k in ("fid", "div1", "fid_k", "fid_g", "div_k", "div_g", "pfc"):
            assert np.isfinite(r[k]), (r["method"], r["style"], k)
    for style in E.SMALL.styles:
        by = {r["method"]: r for r in rows if r["style"] == style and r["mode"] == "random"}
        for k in ("fid", "fid_k", "fid_g"):
            assert by["real"][k] < by["noise"][k], (style, k)
    music = [r for r in rows if r["method"] == "ours" and r["mode"] == "music"]
    assert music and all(np.isfinite(r["melody_r"]) and np.isfinite(r["hit_rate"]) for r in music)


def _quality_styles():
    from conftest import benchmarks_on_path
    benchmarks_on_path()
    import quality_styles
    return quality_styles


def test_held_out_real_is_near_one_when_every_dance_is_like_the_validation_ones():
    qs = _quality_styles()
    rng = np.random.default_rng(3)
    dances = [rng.normal(size=(5, 6)) for _ in range(40)]          # groups of 5 dances: 25 windows
    ref = np.concatenate(dances)
    unit = np.median([E.frechet(rng.normal(size=(25, 6)), ref) for _ in range(20)])
    med, lo, hi = qs.held_out_real(dances, unit, 25)
    assert 0.6 < med < 1.6 and lo <= med <= hi
    # a dance unlike the rest: the groups holding it out score far worse
    odd = dances[:-1] + [rng.normal(3.0, 1.0, size=(5, 6))]
    assert qs.held_out_real(odd, unit, 25)[2] > 3 * hi


def test_held_out_real_needs_enough_windows_in_the_group_and_in_the_rest():
    qs = _quality_styles()
    rng = np.random.default_rng(4)
    assert qs.held_out_real([rng.normal(size=(10, 4)) for _ in range(4)], 1.0, 25) is None
    assert qs.held_out_real([rng.normal(size=(30, 4)), np.zeros((0, 4))], 1.0, 25) is None


def test_snaps_count_bones_that_jump_not_twists_about_them():
    from dance_synth_addon.core import quat
    from dance_synth_addon.core.skeleton import fk
    qs = _quality_styles()
    skel = Skeleton.default()
    T, J = 40, len(skel.names)
    rot = np.tile(quat.identity((1,)), (T, J, 1))
    foot = skel.index["LeftFoot"]
    lateral = np.cross([0.0, 1.0, 0.0], skel.offsets[skel.index["LeftToe"]])
    lateral /= np.linalg.norm(lateral)
    rot[20:, foot] = quat.from_axis_angle(lateral, np.radians(100.0))     # the foot flips in one frame
    twist = skel.offsets[skel.index["LeftHand"]] / np.linalg.norm(skel.offsets[skel.index["LeftHand"]])   # the forearm bone
    rot[10:, skel.index["LeftForeArm"]] = quat.from_axis_angle(twist, np.radians(170.0))  # about the forearm's own bone: no move
    rate, worst = qs.snaps(skel, fk(skel, rot, np.zeros((T, 3)))[0])
    assert np.isclose(rate, 1000.0 / (T - 1)) and 99.0 < worst < 101.0


def test_still_share_counts_windows_under_a_quarter_of_the_mean_horizontal_energy():
    qs = _quality_styles()
    J = 2
    w = np.zeros((4, 3 * J))
    w[:, :J] = [[1.0, 1.0], [0.2, 0.2], [0.3, 0.3], [5.0, 0.0]]     # summed: 2, 0.4, 0.6, 5
    w[:, J:] = 100.0                                                   # vertical energy and acceleration: not counted
    assert qs.still_share(w, 2.0, J) == 0.25                          # under 0.5: the 0.4 window only
    assert np.isnan(qs.still_share(np.zeros((0, 3 * J)), 2.0, J))


def test_energy_at_ends_reads_a_take_that_fades():
    qs = _quality_styles()
    J = 2
    per = E.KINETIC_WINDOW_S / E.KINETIC_HOP_S
    n = int(qs.EDGE_S / E.KINETIC_HOP_S - per) + 1            # windows wholly inside the first EDGE_S
    w = np.zeros((3 * n, 3 * J))
    w[:n, :J] = 1.0                                           # summed: 2 at the start, 0.5 at the end
    w[n:2 * n, :J] = 7.0
    w[2 * n:, :J] = 0.25
    w[:, 2 * J:] = 100.0                                      # accelerations: not energy
    first, last = qs.energy_at_ends(w, 4.0, J)
    assert np.isclose(first, 0.5) and np.isclose(last, 0.125)


def test_per_style_tables_have_as_many_cells_as_headers():
    qs = _quality_styles()
    take = {"fid_k": 2.0, "skate": 0.5, "slide": 1.0, "seam": 0.9, "below": 0.0, "travel": 3.0, "jitter": 1.0,
            "snaps": (0.5, 50.0), "still": 0.1, "ends": (1.0, 0.5)}
    res = {"unit": 1.0, "real_travel": [3.0], "held_out": (1.5, 1.0, 3.0), "all_travel": (2.0, 6.0),
           "real_below": 0.01, "n_val": 1, "real_snaps": (1.0, 60.0), "real_still": 0.0, "train_still": 0.02,
           "random": [take] * 2, "music": [take] * 2}
    lines = qs.table([("waltz", res), ("tango", None)])
    tables, cur = [], []
    for ln in lines + [""]:
        if ln.startswith("|"):
            cur.append(ln)
        elif cur:
            tables.append(cur)
            cur = []
    assert len(tables) == 2
    for t in tables:
        cells = [ln.count("|") for ln in t]
        assert len(t) == 2 + 3 and len(set(cells)) == 1, t      # header, rule, 2 modes + tango


def test_the_style_classifier_trains_on_one_torch_thread_and_is_the_same_twice():
    """Two torch threads split sums by how busy the machine is, so the benchmark's classifier
    trains on one (one_thread restores the caller's count); trained twice it is the same net."""
    import torch
    skel = Skeleton.default()
    rng = np.random.default_rng(0)
    from dance_synth_addon.core import features, quat
    seqs = []
    for i, style in enumerate(("waltz", "salsa") * 2):
        T = 200
        rot = quat.exp(np.cumsum(rng.normal(0, 0.03 * (1 + i % 2), (T, len(skel.names), 3)), axis=0))
        root = np.column_stack([np.zeros(T), np.full(T, 0.9), np.arange(T) / 100])
        seqs.append({"style": style, "features": features.encode(skel, rot, root, 30.0).astype(np.float32)})
    cfg = E.EvalConfig(styles=("waltz", "salsa"), clf_window=60, clf_epochs=1, clf_batches=3)
    before = torch.get_num_threads()
    seen = []
    orig = E._train_classifier

    def spy(*a):
        seen.append(torch.get_num_threads())
        return orig(*a)
    E._train_classifier = spy
    try:
        a, _ = E.train_classifier(seqs, [], ["waltz", "salsa"], cfg, skel, log=lambda *_: None)
        b, _ = E.train_classifier(seqs, [], ["waltz", "salsa"], cfg, skel, log=lambda *_: None)
    finally:
        E._train_classifier = orig
    assert seen == [1, 1] and torch.get_num_threads() == before
    for p, q in zip(a.net.parameters(), b.net.parameters()):
        assert torch.equal(p, q)


def test_seam_of_names_the_fastest_joint_in_the_first_seconds_and_its_ratio():
    from conftest import benchmarks_on_path
    benchmarks_on_path()
    import seams
    skel = Skeleton.default()
    T, J, fps = 300, len(skel.names), 30.0
    rng = np.random.default_rng(5)
    pos = np.cumsum(rng.normal(0, 0.02, (T, J, 3)), axis=0)
    hand = skel.index["RightHand"]
    pos[20:, hand] += [0.5, 0.0, 0.0]                     # a 15 m/s jump at frame 20: 0.67 s in
    ratio, joint, t = seams.seam_of(skel, pos, fps)
    assert joint == "RightHand" and np.isclose(t, 20 / fps)
    assert np.isclose(ratio, E.seam_ratio(pos, fps, 1.5)) and ratio > 5


def test_travel_of_each_30_s_stretch_and_its_farthest():
    """A dancer walking out at 0.1 m/s for 40 s and back for 40 s: each 30 s stretch (every 5 s)
    goes its own way; farthest is the largest of them, and a 30 s take is one stretch."""
    from dance_synth_addon.core import stage
    fps = 30
    t = np.arange(80 * fps) / fps
    x = np.where(t < 40, 0.1 * t, 8.0 - 0.1 * t)
    xz = np.stack([x, np.zeros_like(x)], -1)
    st = stage.stretch_travels(xz, fps)
    starts = np.arange(0, len(t) - 30 * fps + 1, 5 * fps) / fps
    assert len(st) == len(starts)
    # a stretch from s goes out until 40 s, then back; its farthest is the larger excursion
    want = [max(np.abs(x[int(s * fps):int(s * fps) + 30 * fps] - x[int(s * fps)])) for s in starts]
    assert np.allclose(st, want) and np.isclose(st[0], 0.1 * (30 - 1 / fps))
    assert stage.farthest(xz, fps) == max(st) and len(stage.stretch_travels(xz[:30 * fps], fps)) == 1
