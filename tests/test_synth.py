"""generate(): determinism, bad input, random and controlled modes, foot lock, stroke logic, CLI."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, smooth_noise_reference
from dance_synth_addon.core import control, footlock, noise, quat, stroke, synth, weights
from dance_synth_addon.core.errors import InputError, MelodyError
from dance_synth_addon.core.skeleton import Skeleton, fk


def test_same_seed_same_motion_bit_for_bit(tiny_model):
    a = synth.generate("waltz", 3.0, seed=7, takes=2, model=tiny_model)
    b = synth.generate("waltz", 3.0, seed=7, takes=2, model=tiny_model)
    c = synth.generate("waltz", 3.0, seed=8, takes=2, model=tiny_model)
    for x, y in zip(a, b):
        assert np.array_equal(x.local_rot, y.local_rot) and np.array_equal(x.root_pos, y.root_pos)
    assert not np.array_equal(a[0].local_rot, c[0].local_rot)
    assert not np.array_equal(a[0].local_rot, a[1].local_rot)   # takes differ
    assert a[0].frames == 90 and a[0].name == "waltz_s7_t1"


def test_melody_switches_control_on(tiny_model):
    flat = synth.generate("waltz", 2.0, seed=1, model=tiny_model)[0]
    ramp = synth.generate("waltz", 2.0, seed=1, model=tiny_model, melody=np.linspace(0, 1, 60))[0]
    assert not np.allclose(flat.local_rot, ramp.local_rot)
    assert ramp.requested is not None and np.isclose(np.percentile(ramp.requested, 95), 5.0)
    # a flat curve (silence) is valid and still dances
    still = synth.generate("waltz", 2.0, seed=1, model=tiny_model, melody=np.zeros(60))[0]
    assert np.all(np.isfinite(still.local_rot))


def test_melody_speed_index_gives_the_raw_melody_line():
    """The feature velocities of the melody joints sum to the unsmoothed dance melody line."""
    from dance_synth_addon.core import features, melody
    from dance_synth_addon.core.skeleton import MELODY_JOINTS
    skel = Skeleton.default()
    rng = np.random.default_rng(0)
    T = 40
    rot = quat.exp(np.cumsum(rng.normal(0, 0.05, (T, len(skel.names), 3)), axis=0))
    root = np.cumsum(rng.normal(0, 0.02, (T, 3)), axis=0) + [0, 0.9, 0]
    x = features.encode(skel, rot, root, 30.0)
    sp = features.melody_speed_index(skel)
    raw = np.linalg.norm(x[:, sp], axis=-1).sum(-1)
    pos, _ = fk(skel, rot, root)
    ref = np.linalg.norm(np.diff(pos[:, skel.idx(MELODY_JOINTS)], axis=0), axis=-1).sum(-1) * 30.0
    assert np.allclose(raw[1:], ref, atol=1e-9)
    # and with no smoothing the melody line is that same sum
    assert np.allclose(melody.dance_melody_line(pos, 30.0, skel.idx(MELODY_JOINTS))[1:].mean(), ref.mean(), rtol=0.05)


def test_control_loop_gain_zero_is_the_open_loop_trend(tiny_model):
    from dance_synth_addon.core import melody
    target = np.sin(np.linspace(0, 6, 90)) + 3.0
    loop = control.ControlLoop(tiny_model, target, 0.0, tiny_model.styles[0])
    sig = loop.signal(40, np.zeros((2, tiny_model.D), np.float32))
    want = melody.control_signal(target, tiny_model.fps)[40] / tiny_model.control_scale
    assert np.allclose(sig, want[None], atol=1e-6)
    assert np.allclose(loop.open_loop()[40], want)
    assert np.all(loop.noise_gain == 1.0)          # open loop samples at the user's temperature
    with pytest.raises(InputError, match="gain"):
        control.ControlLoop(tiny_model, target, -1.0, tiny_model.styles[0])


def test_control_loop_add_equals_its_signal_through_the_control_convs(tiny_model):
    """generate()'s path (open-loop trend in the precomputed terms, feedback added per frame) gives
    the terms of the melody inputs signal() defines, frame after frame as the level moves."""
    net = tiny_model.net
    rng = np.random.default_rng(1)
    target = np.abs(rng.normal(3.0, 1.0, 120))
    fast, ref = (control.ControlLoop(tiny_model, target, 4.0, tiny_model.styles[0]) for _ in range(2))
    P = fast.P
    static = rng.normal(size=(120, net.cond_dim)).astype(np.float32)
    static[:, :P] = 0.0
    with_trend = static.copy()
    with_trend[:, :P] = fast.open_loop()
    for t in range(25, 60):
        frames = rng.normal(size=(3, tiny_model.D)).astype(np.float32)
        got = fast.add(net.cond_terms(with_trend[t])[None], t, frames)
        c = np.repeat(static[t][None], 3, axis=0)
        c[:, :P] = ref.signal(t, frames)
        want = net.cond_terms(c)
        assert np.allclose(got, want, atol=1e-4 * (1 + np.abs(want).max())), t
        assert np.array_equal(fast.noise_gain, ref.noise_gain)


def test_control_loop_integral_builds_up_on_a_steady_error_and_leaks_away(tiny_model):
    target = np.full(200, 6.0)
    target[100:] = 0.0
    loop = control.ControlLoop(tiny_model, target, 4.0, tiny_model.styles[0])
    rest = np.zeros((1, tiny_model.D), np.float32)
    rest[:, loop.sp] = -loop.sp_mean / loop.sp_std        # melody joints still: the level stays 0
    fb = [float(loop._error(t, rest)[0]) for t in range(200)]
    S = tiny_model.seed_frames
    assert fb[S - 1] == 0.0                                 # nothing in the seed frames
    assert fb[S] > 6.0 and fb[99] > fb[60] > fb[S + 1] > fb[S]   # a take stuck below the request is pushed harder
    # leaky: bounded by error * (1 + INTEGRAL * tau), and it decays once the error is gone
    assert fb[99] < 6.0 * (1 + control.INTEGRAL * control.INTEGRAL_TAU_S) + 1e-6
    tau = control.INTEGRAL_TAU_S * tiny_model.fps
    assert abs(fb[100 + int(tau)] / fb[100] - np.exp(-int(tau) / tau)) < 1e-3
    assert np.all(loop.noise_gain > 0)


def test_control_loop_widens_sampling_of_a_slow_take_and_narrows_a_fast_one(tiny_model):
    target = np.full(90, 6.0)
    loop = control.ControlLoop(tiny_model, target, control.CONTROL_GAIN, tiny_model.styles[0])
    speed = np.array([0.0, 6.0, 1e3])               # m/s of the melody joints: still, on target, far too fast
    frames = np.zeros((3, tiny_model.D), np.float32)
    frames[:, loop.sp] = -loop.sp_mean / loop.sp_std   # every melody joint at rest ...
    frames[:, loop.sp[0, 0]] = (speed - loop.sp_mean[0, 0]) / loop.sp_std[0, 0]   # ... but the first, along x
    loop.add(np.zeros((3, loop.w_feedback.shape[0]), np.float32), 40, frames)
    g = loop.noise_gain[:, 0]
    assert g[0] > 1.0 and abs(g[1] - 1.0) < 1e-3 and g[2] == control.NOISE_RANGE[0], g
    assert np.all((g >= control.NOISE_RANGE[0]) & (g <= control.NOISE_RANGE[1]))


def test_energy_guard_widens_under_the_style_floor_and_narrows_over_its_ceiling(tiny_model):
    guard = control.EnergyGuard(tiny_model, tiny_model.styles[0], 3)
    assert np.all(guard.noise_gain == 1.0)
    st = tiny_model.melody_stats[tiny_model.styles[0]]
    assert abs(guard.floor - (st["mean"] - control.GUARD_FLOOR_STD * st["std"])) < 1e-9
    assert abs(guard.ceil - (st["mean"] + control.GUARD_CEIL_STD * st["std"])) < 1e-9
    speed = np.array([0.0, guard.floor + 1.0, 1e3])   # m/s of the melody joints: still, in range, frantic
    frames = np.zeros((3, tiny_model.D), np.float32)
    frames[:, guard.sp] = -guard.sp_mean / guard.sp_std
    frames[:, guard.sp[0, 0]] = (speed - guard.sp_mean[0, 0]) / guard.sp_std[0, 0]
    S = tiny_model.seed_frames
    guard.update(S - 1, frames)
    assert np.all(guard.noise_gain == 1.0)                    # seed frames: untouched
    guard.level = None                                        # restart the average at these speeds
    guard.update(S, frames)
    g = guard.noise_gain[:, 0]
    want0 = min(np.exp(control.GUARD_FOLLOW * max(guard.floor, 0.0) / guard.std), control.GUARD_MAX)
    assert guard.floor + 1.0 < guard.ceil
    assert abs(g[0] - want0) < 1e-5 and g[1] == 1.0 and abs(g[2] - control.GUARD_MIN) < 1e-6, g
    assert np.all(g <= control.GUARD_MAX)


def test_random_mode_guard_spread_reaches_the_sampling(tiny_model, monkeypatch):
    """Same seed, guard never acting (floor out of reach) vs always at its widest: the takes
    differ and stay finite."""
    monkeypatch.setattr(control, "GUARD_FLOOR_STD", 1e9)
    b = synth.generate(tiny_model.styles[0], 3.0, seed=4, model=tiny_model, foot_lock=False)[0]
    monkeypatch.setattr(control, "GUARD_FLOOR_STD", -1e9)     # every frame under the floor: widest spread
    c = synth.generate(tiny_model.styles[0], 3.0, seed=4, model=tiny_model, foot_lock=False)[0]
    assert not np.allclose(b.local_rot, c.local_rot)
    assert np.all(np.isfinite(c.local_rot))


def test_closed_loop_control_follows_the_requested_line():
    """Bundled weights: the produced melody line follows drawn curves far better with feedback
    (measured over several curves in benchmarks/control.py; this pins the effect, not the number)."""
    if not os.path.exists(weights.DEFAULT_PATH):
        pytest.skip("no bundled weights file")
    from dance_synth_addon.core import melody
    model = synth.load_model()
    n = int(20 * model.fps)
    curve = melody.preset_curve("PULSES", n, model.fps, 60.0)
    r = {g: np.mean([m.info["melody_r"] for m in synth.generate("salsa", 20.0, seed=2, takes=2, melody=curve,
                                                               model=model, control_gain=g)]) for g in (0.0, 4.0)}
    assert r[4.0] > 0.5 and r[4.0] > r[0.0] + 0.2, r


@pytest.mark.parametrize("kw,err,msg", [
    (dict(style="tango"), InputError, "valid styles: waltz, salsa"),
    (dict(seconds=0), InputError, "positive"),
    (dict(seconds=-3), InputError, "positive"),
    (dict(seconds=float("nan")), InputError, "positive"),
    (dict(seconds=0.1), InputError, "at least"),
    (dict(seconds=1801), InputError, "at most 1800 s \\(30 minutes\\).*got 1801 s"),
    (dict(seed=-5), InputError, "seed must be"),
    (dict(seed=2 ** 63), InputError, "seed must be"),
    (dict(seed=1.5), InputError, "seed must be"),
    (dict(take=0), InputError, "take must be"),
    (dict(takes=2, take=17), InputError, "take must be"),
    (dict(takes=17), InputError, "1 to 16"),
    (dict(takes=0), InputError, "1 to 16"),
    (dict(temperature=-1), InputError, "temperature"),
    (dict(noise_correlation=1.0), InputError, "noise_correlation"),
    (dict(melody=[]), MelodyError, "empty"),
    (dict(melody=[0.0, np.nan, 1.0]), MelodyError, "NaN"),
])
def test_bad_input(tiny_model, kw, err, msg):
    args = dict(style="waltz", seconds=2.0, model=tiny_model)
    args.update(kw)
    with pytest.raises(err, match=msg):
        synth.generate(**args)


def test_correlated_sampling_noise_lowers_jitter(tiny_model):
    """AR(1) sampling noise: same marginal spread per frame, far less frame-to-frame change."""
    white = synth.generate("waltz", 6.0, seed=3, model=tiny_model, noise_correlation=0.0, foot_lock=False)[0]
    smooth = synth.generate("waltz", 6.0, seed=3, model=tiny_model, noise_correlation=0.95, foot_lock=False)[0]
    jitter = lambda m: np.abs(np.diff(m.local_rot, 2, axis=0)).mean()  # noqa: E731
    assert jitter(smooth) < 0.7 * jitter(white)


def test_cancel_and_progress(tiny_model):
    seen = []
    synth.generate("salsa", 10.0, model=tiny_model, progress=seen.append)
    assert seen[-1] == 1.0 and all(0 <= f <= 1 for f in seen) and len(seen) > 2
    from dance_synth_addon.core.errors import Cancelled
    with pytest.raises(Cancelled):
        synth.generate("salsa", 10.0, model=tiny_model, cancel=lambda: True)


def test_leg_ik_reaches_target_bending_the_knee_about_its_hinge_only():
    """footlock's IK puts the ankle on reachable targets; the knee turns about its hinge (the
    knee frame's -X) and nothing else, so the shin never twists or swings sideways off the thigh."""
    rng = np.random.default_rng(0)
    skel = Skeleton.default()
    J = len(skel.names)
    T = 50
    rot = quat.exp(rng.normal(0, 0.3, (T, J, 3)))
    root = np.zeros((T, 3))
    pos, grot = fk(skel, rot, root)
    i = skel.index
    h, k, a = i["LeftUpLeg"], i["LeftLeg"], i["LeftFoot"]
    target = pos[:, a] + rng.normal(0, 0.05, (T, 3))
    hinge = quat.rotate(grot[:, k], np.broadcast_to([-1.0, 0.0, 0.0], (T, 3)))
    rot2, pos2, grot2 = rot.copy(), pos.copy(), grot.copy()
    footlock._reach(skel, rot2, pos2, grot2, (h, k, a), target, np.ones(T, bool), hinge)
    p2, g2 = fk(skel, rot2, root)
    assert np.allclose(p2, pos2) and np.allclose(np.abs(np.sum(g2 * grot2, -1)), 1.0)    # state kept in step
    # reachable by turning about the hinge: u . w(theta) spans P +- |(Q, R)| (footlock.HingeLeg.solve)
    u, w = pos[:, h] - pos[:, k], pos[:, a] - pos[:, k]
    hn = hinge / np.linalg.norm(hinge, axis=-1, keepdims=True)
    P = np.sum(u * hn, -1) * np.sum(w * hn, -1)
    M = np.sqrt(np.maximum(np.sum(u * u, -1) - np.sum(u * hn, -1) ** 2, 0) * np.maximum(np.sum(w * w, -1) - np.sum(w * hn, -1) ** 2, 0))
    d2 = np.sum(u * u, -1) + np.sum(w * w, -1) - 2 * P
    dist = np.linalg.norm(target - pos[:, h], axis=-1)
    full = np.sqrt(d2 + 2 * M)                              # the hinge's full stretch
    reach = (dist > np.sqrt(np.maximum(d2 - 2 * M, 0)) + 1e-3) & (dist < (1 - footlock.SOFT_REACH) * full - 1e-3)
    assert reach.sum() > 15 and np.abs(p2[reach, a] - target[reach]).max() < 1e-6
    # near and past full stretch (soft IK): on the line to the target, eased short of it, knee bent
    far = dist > (1 - footlock.SOFT_REACH) * full + 1e-3
    band = footlock.SOFT_REACH * full[far]
    want = full[far] - band * np.exp(-(dist[far] - (full[far] - band)) / band)
    got = p2[far, a] - pos2[far, h]
    assert far.sum() >= 3, far.sum()
    # (the solver stays 0.1 mm short of the bones' summed length)
    assert np.allclose(np.linalg.norm(got, axis=-1), want, atol=1.1e-4) and np.all(want < full[far])
    assert np.allclose(got / np.linalg.norm(got, axis=-1, keepdims=True),
                       (target - pos[:, h])[far] / dist[far, None], atol=1e-6)
    assert np.allclose(np.abs(np.sum(g2[:, a] * grot[:, a], -1)), 1.0)                 # the foot keeps its turn
    change = quat.mul(rot2[:, k], quat.inv(rot[:, k]))       # in the thigh's frame (old frame)
    axis_thigh = quat.rotate(quat.inv(grot[:, h]), hinge)
    v = change[:, 1:] / np.maximum(np.linalg.norm(change[:, 1:], axis=-1, keepdims=True), 1e-12)
    turned = np.linalg.norm(change[:, 1:], axis=-1) > 1e-6
    assert turned.sum() > 30
    assert np.allclose(np.abs(np.sum(v * axis_thigh, -1))[turned], 1.0, atol=1e-6)


def standing(T):
    """The dance skeleton in its rest pose for T frames, hips at 0.8 m (knees can bend: pinned
    feet stay reachable) -> (skel, local_rot, root_pos)."""
    skel = Skeleton.default()
    root = np.zeros((T, 3))
    root[:, 1] = 0.80
    return skel, quat.identity((T, len(skel.names))), root


def test_foot_lock_reduces_sliding():
    T = 60
    skel, rot, root = standing(T)
    root[:, 2] = np.linspace(0, 0.3, T)           # the body drifts while the feet should stay
    contacts = np.ones((T, 2))
    before = footlock.foot_skate(skel, rot, root, contacts, 30.0)
    locked = footlock.lock_feet(skel, rot, root, contacts)
    after = footlock.foot_skate(skel, locked, root, contacts, 30.0)
    print(f"foot skate during contact: {before:.3f} -> {after:.3f} m/s")
    assert before > 0.1 and after < 0.002
    p, _ = fk(skel, locked, root)
    i = skel.index
    mid = 0.5 * (p[:, i["LeftUpLeg"]] + p[:, i["LeftFoot"]])
    assert np.all(p[:, i["LeftLeg"], 2] > mid[:, 2])   # knees bend forward, not backward


def test_foot_lock_keeps_the_ball_of_a_pivoting_foot_in_place():
    """A planted foot that pivots (90 degrees about up, a salsa turn) turns about its ball: the ball
    stays, the ankle goes round it, the foot keeps its turn. Pinning the ankle instead swung the
    ball round it (salsa skating 2-3x the real dances')."""
    T = 30
    skel, rot, root = standing(T)
    i = skel.index
    rot[:, i["LeftFoot"]] = quat.from_axis_angle(np.broadcast_to([0.0, 1.0, 0.0], (T, 3)), np.linspace(0.0, np.pi / 2, T))
    contacts = np.ones((T, 2))
    p0, _ = fk(skel, rot, root)
    locked = footlock.lock_feet(skel, rot, root, contacts)
    p, g = fk(skel, locked, root)
    ball = p[:, i["LeftToe"], [0, 2]]
    drift = np.linalg.norm(ball - ball.mean(0), axis=-1).max()
    swing0 = np.linalg.norm(p0[:, i["LeftToe"], [0, 2]] - p0[0, i["LeftToe"], [0, 2]], axis=-1).max()
    ankle = np.linalg.norm(p[:, i["LeftFoot"], [0, 2]] - p[0, i["LeftFoot"], [0, 2]], axis=-1).max()
    print(f"ball moves {100 * drift:.2f} cm (unlocked {100 * swing0:.1f} cm), ankle {100 * ankle:.1f} cm")
    assert swing0 > 0.1 and drift < 0.002 and ankle > 0.1
    fwd = np.broadcast_to([0.0, 0.0, 1.0], (T, 3))
    np.testing.assert_allclose(quat.rotate(g[:, i["LeftFoot"]], fwd), quat.rotate(rot[:, i["LeftFoot"]], fwd), atol=1e-6)


def test_foot_lock_plants_a_hovering_contact_on_the_floor():
    """A contact whose foot hovers 3 cm over the floor (the model's, as the data it learnt from
    had its floor 2 cm under the balls) comes down: its lowest point touches the floor."""
    T = 20
    skel, rot, root = standing(T)
    i = skel.index
    x = np.array([1.0, 0.0, 0.0])
    for j, deg in (("LeftUpLeg", -20.0), ("LeftLeg", 40.0), ("LeftFoot", -20.0)):   # knee bent, foot flat
        rot[:, i[j]] = quat.from_axis_angle(x, np.radians(deg))

    def left_lowest(r):
        p, g = fk(skel, r, root)
        tip = p[:, i["LeftToe"]] + quat.rotate(g[:, i["LeftToe"]], np.broadcast_to(skel.tips["LeftToe"], (T, 3)))
        return np.minimum.reduce([p[:, i["LeftFoot"], 1], p[:, i["LeftToe"], 1], tip[:, 1]])
    root[:, 1] += 0.03 - left_lowest(rot).min()
    contacts = np.zeros((T, 2))
    contacts[5:15, 0] = 1.0
    np.testing.assert_allclose(left_lowest(rot), 0.03, atol=1e-9)
    assert np.abs(left_lowest(footlock.lock_feet(skel, rot, root, contacts))[5:15]).max() < 1e-3


@pytest.mark.parametrize("planted", [True, False])
def test_foot_lock_keeps_toe_and_tip_over_the_floor(planted):
    """A foot pitched steeply down, its toes bent back up: ball and tip both start under the floor.
    Lifting only the lower one (the tip) left the ball under (1.7 cm in a modern take); a foot with
    no contact in the whole take was skipped (4.7 cm under in a cha-cha take)."""
    T = 10
    skel, rot, root = standing(T)
    i = skel.index
    rot[:, i["LeftFoot"]] = quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(70.0))
    rot[:, i["LeftToe"]] = quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(-60.0))
    contacts = np.full((T, 2), 1.0 if planted else 0.0)
    if not planted:             # ankles over the floor, nothing to pin: only the toes are under
        root[:, 1] = skel.rest_hips_height() + 0.02

    def lowest(r):
        p, g = fk(skel, r, root)
        tip = p[:, i["LeftToe"]] + quat.rotate(g[:, i["LeftToe"]], np.broadcast_to(skel.tips["LeftToe"], (T, 3)))
        return p[:, i["LeftToe"], 1].min(), tip[:, 1].min()

    before = lowest(rot)
    after = lowest(footlock.lock_feet(skel, rot, root, contacts))
    print(f"ball, tip height: {before} -> {after}")
    assert min(before) < -0.02 and min(after) > (-1e-3 if planted else footlock.SWING_CLEARANCE - 1e-3)


def test_stroke_to_keys_and_merge():
    xs = [10.2, 12.0, 11.0, 20.7, 30.1]
    ys = [0.0, 1.0, 0.5, 1.0, 0.0]
    keys = stroke.stroke_to_keys(xs, ys)
    assert keys[0, 0] == 11 and keys[-1, 0] == 30 and np.all(np.diff(keys[:, 0]) == 1)
    old = np.column_stack([np.arange(0, 50, 5.0), np.full(10, 9.0)])
    merged = stroke.merge_keys(old, keys)
    inside = (merged[:, 0] >= 11) & (merged[:, 0] <= 30)
    assert np.all(merged[inside, 1] < 2) and np.all(merged[~inside, 1] == 9.0)
    assert np.all(np.diff(merged[:, 0]) > 0)
    with pytest.raises(MelodyError):
        stroke.stroke_to_keys([5.0, 5.4], [0.0, 1.0])


def test_cli_generate_and_styles(tmp_path, tiny_weights_path):
    env = dict(os.environ, PYTHONPATH=ROOT)
    out = tmp_path / "take.bvh"
    r = subprocess.run([sys.executable, "-m", "dance_synth_addon.core", "generate", "--midi",
                        os.path.join(ROOT, "examples", "example_song.mid"), "--style", "salsa", "--seconds", "3",
                        "--takes", "2", "--out", str(out), "--json", str(tmp_path / "s.json"),
                        "--weights", tiny_weights_path], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "take_1.bvh").exists() and (tmp_path / "take_2.bvh").exists()
    s = json.loads((tmp_path / "s.json").read_text())
    assert [t["frames"] for t in s["takes"]] == [90, 90]
    r = subprocess.run([sys.executable, "-m", "dance_synth_addon.core", "generate", "--style", "nope",
                        "--out", str(out), "--weights", tiny_weights_path], env=env, capture_output=True, text=True)
    assert r.returncode == 2 and "valid styles: waltz, salsa" in r.stderr
    r = subprocess.run([sys.executable, "-m", "dance_synth_addon.core", "styles", "--weights", tiny_weights_path],
                       env=env, capture_output=True, text=True)
    assert r.stdout.split() == ["waltz", "salsa"]


def test_cli_melody_follow_reaches_the_model(tmp_path, tiny_weights_path):
    env = dict(os.environ, PYTHONPATH=ROOT)
    outs = []
    for gain in ("0", "4"):
        out = tmp_path / f"g{gain}.bvh"
        r = subprocess.run([sys.executable, "-m", "dance_synth_addon.core", "generate", "--midi",
                            os.path.join(ROOT, "examples", "example_song.mid"), "--style", "salsa", "--seconds", "3",
                            "--melody-follow", gain, "--out", str(out), "--weights", tiny_weights_path],
                           env=env, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        outs.append(out.read_text())
    assert outs[0] != outs[1]


def test_music_lines_map_by_distribution_and_curves_linearly(tmp_path, tiny_weights_path):
    """The core CLI asks for --audio/--midi lines through melody.match_to_style and for a --melody CSV
    (a drawn curve) through fit_to_style; generate() refuses an unknown source."""
    import argparse
    from dance_synth_addon.core import cli, melody
    ap = argparse.ArgumentParser()
    cli.add_generate_args(ap)
    csv = tmp_path / "m.csv"
    csv.write_text("".join(f"{t / 30:.4f},{np.sin(t / 9) ** 2:.4f}\n" for t in range(90)))
    for src, fit in (("--midi", melody.match_to_style), ("--melody", melody.fit_to_style)):
        path = os.path.join(ROOT, "examples", "example_song.mid") if src == "--midi" else str(csv)
        a = ap.parse_args([src, path, "--style", "waltz", "--seconds", "3", "--weights", tiny_weights_path])
        model, takes = cli.run_generate(a)
        line, _ = cli.melody_from_args(a, model.fps)
        assert np.allclose(takes[0].requested, fit(line[:90], model.melody_stats["waltz"]))
    assert not np.allclose(melody.match_to_style(line[:90], model.melody_stats["waltz"]),
                           melody.fit_to_style(line[:90], model.melody_stats["waltz"]))     # the two differ here
    with pytest.raises(InputError, match="melody source"):
        synth.generate("waltz", 2.0, model=model, melody=line[:60], melody_source="audio")


def test_smooth_noise_is_unit_variance_and_order_two_is_smoother():
    def run(order, rho, n=3000):
        src = noise.SmoothNoise([np.random.default_rng([5, k]) for k in range(2)], 64, rho, order)
        return np.stack([src.next() for _ in range(n)])           # (n, 2, 64)
    for order in (1, 2):
        e = run(order, 0.9)
        assert abs(e.var() - 1.0) < 0.1, (order, e.var())
    acc = {o: np.diff(run(o, 0.9), 2, axis=0).var() for o in (1, 2)}
    assert acc[2] < 0.25 * acc[1], acc
    with pytest.raises(InputError, match="order"):
        noise.SmoothNoise([np.random.default_rng(0)], 4, 0.9, 3)


def test_smooth_noise_chunks_equal_the_frame_by_frame_filter():
    """The chunked filter (products with the impulse responses) gives what the recurrence gives one
    frame at a time on the same white draws, across chunk boundaries, for both orders."""
    rho, dim, n = 0.9, 5, 3 * noise.WHITE_CHUNK + 7
    for order in (1, 2):
        src = noise.SmoothNoise([np.random.default_rng([7, k]) for k in range(3)], dim, rho, order)
        got = np.stack([src.next() for _ in range(n)])             # (n, 3, dim)
        want = smooth_noise_reference([[7, k] for k in range(3)], dim, rho, order, n)
        assert got.dtype == np.float32 and got.shape == want.shape
        assert np.abs(got - want).max() < 1e-5, (order, np.abs(got - want).max())


def test_seam_is_inertialized_without_touching_the_seed():
    """A jump between the last seed frame and the first generated one is blended out: positions and
    velocities continue at the seam, the seed frames are unchanged, the motion is the generated
    one again a few half-lives later."""
    from dance_synth_addon.core import seam
    T, J, fps, at = 120, 3, 30.0, 30
    t = np.arange(T) / fps
    rv = np.zeros((T, J, 3))
    rv[:, :, 1] = 0.5 * t[:, None]                      # a steady turn ...
    rv[at:, 1, 0] += 1.2                                # ... and a 69 degree jump of joint 1 at the seam
    rot = quat.exp(rv)
    root = np.column_stack([0.4 * t, np.full(T, 0.9), np.zeros(T)])
    root[at:, 0] += 0.3
    r2, p2 = seam.inertialize(rot, root, at, fps)
    assert np.allclose(r2[:at], quat.continuity(rot, axis=0)[:at]) and np.allclose(p2[:at], root[:at])
    step = np.degrees(2 * np.arccos(np.clip(np.abs(quat.mul(quat.inv(r2[:-1]), r2[1:])[..., 0]), 0, 1)))
    assert step[at - 1].max() < 3 * step[at - 5].max() + 1.0      # no jump left (it was 69 degrees)
    assert abs((p2[at, 0] - p2[at - 1, 0]) - (root[1, 0] - root[0, 0])) < 1e-3
    late = int(at + 8 * seam.HALFLIFE_S * fps)
    assert np.abs(p2[late:] - root[late:]).max() < 0.01
    d = quat.mul(quat.inv(r2[late:]), quat.continuity(rot, axis=0)[late:])
    assert np.degrees(2 * np.arccos(np.clip(np.abs(d[..., 0]), 0, 1))).max() < 1.0


def test_splice_places_the_continuation_at_the_old_seed_frames():
    """seam.splice: the continuation's first frame takes the heading and floor position of the old
    take's first seed frame, the old frames before it are kept, the lengths add up."""
    from dance_synth_addon.core import seam
    rng = np.random.default_rng(4)
    J, S = 4, 5
    old_rot = quat.exp(rng.normal(0, 0.3, (20, J, 3)))
    old_root = np.cumsum(rng.normal(0, 0.05, (20, 3)), axis=0) + [0, 0.9, 0]
    new_rot = quat.exp(rng.normal(0, 0.3, (12, J, 3)))
    new_root = np.cumsum(rng.normal(0, 0.05, (12, 3)), axis=0) + [3.0, 0.9, -2.0]
    rot, root, c = seam.splice(old_rot, old_root, np.zeros((20, 2)), new_rot, new_root, np.ones((12, 2)), S)
    assert rot.shape == (27, J, 4) and root.shape == (27, 3) and c.shape == (27, 2)
    assert np.allclose(root[:15], old_root[:15]) and np.allclose(c[15:], 1.0)
    assert np.allclose(root[15, [0, 2]], old_root[15, [0, 2]]) and abs(root[15, 1] - new_root[0, 1]) < 1e-12
    assert abs(quat.yaw(rot[15, 0]) - quat.yaw(old_rot[15, 0])) < 1e-9
    same = quat.mul(quat.inv(rot[:15]), old_rot[:15])
    assert np.allclose(np.abs(same[..., 0]), 1.0)


def test_feet_are_locked_after_beat_sync(tiny_model):
    """Beat Sync re-times the take, then the feet are pinned on the frames that are kept: the
    synced, locked take is the synced take with lock_feet applied, and slides no more than it."""
    from dance_synth_addon.core import beats
    grid = beats.grid(110.0, 11.0).times
    kw = dict(seed=3, model=tiny_model, beats=grid, beat_sync=1.0)
    free = synth.generate("waltz", 10.0, foot_lock=False, **kw)[0]
    locked = synth.generate("waltz", 10.0, foot_lock=True, **kw)[0]
    assert free.info["beat_anchors"] > 0 and np.array_equal(free.contacts, locked.contacts)
    expect = footlock.lock_feet(tiny_model.skel, free.local_rot, free.root_pos, free.contacts)
    assert np.allclose(locked.local_rot, expect, atol=1e-9)
    slide = lambda m: footlock.foot_skate(tiny_model.skel, m.local_rot, m.root_pos, m.contacts, m.fps)  # noqa: E731
    assert slide(locked) <= slide(free) + 1e-9


def test_foot_lock_eases_between_two_pins_without_a_jump():
    """Two contacts of one foot 6 frames apart, their pins 0.3 m apart: the foot travels between
    them over the gap; no frame carries it much farther than its share (it jumped 0.4 of the
    distance in one frame where one pin's ease-out met the next one's ease-in)."""
    T = 50
    skel, rot, root = standing(T)
    root[:, 2] = np.linspace(0, 0.5, T)                # the body walks on; the foot is planted twice
    contacts = np.zeros((T, 2))
    contacts[0:20, 0] = contacts[26:50, 0] = 1
    locked = footlock.lock_feet(skel, rot, root, contacts)
    ankle = fk(skel, locked, root)[0][:, skel.index["LeftFoot"]]
    step = np.linalg.norm(np.diff(ankle, axis=0), axis=-1)
    gap = np.linalg.norm(ankle[30] - ankle[10])
    print(f"pins {gap:.3f} m apart; largest step {step.max():.3f} m")
    assert gap > 0.25 and np.abs(ankle[2:18] - ankle[10]).max() < 1e-3   # pinned during the contact
    assert step.max() < 0.3 * gap


def test_contact_gaps_of_a_frame_or_two_do_not_release_the_foot():
    c = np.zeros(40)
    c[2:10] = c[11:20] = c[22:30] = c[33:38] = 1       # gaps of 1, 2 and 3 frames
    assert footlock.contact_segments(c) == [(2, 30), (33, 38)]
    assert footlock.contact_segments(c, max_gap=0) == [(2, 10), (11, 20), (22, 30), (33, 38)]
    assert footlock.contact_segments(np.ones(5)) == [(0, 5)] and footlock.contact_segments(np.zeros(5)) == []


def test_pin_ramps_ease_in_and_out_without_a_kink():
    """The pin weight rises and falls as a smoothstep: its steps are smallest at both ends of the
    ease (a linear ease starts and stops the foot at full speed, 7-15 Hz power in the legs)."""
    w = footlock._ramps(40, [(15, 25)])[0]
    ease = w[15 - footlock.BLEND_FRAMES - 1:16]                 # 0 ... 1 into the contact
    d = np.diff(ease)
    assert ease[0] == 0 and ease[-1] == 1 and np.all(d > 0)
    assert d[0] < d[len(d) // 2] and d[-1] < d[len(d) // 2]
    assert np.allclose(w[24:24 + footlock.BLEND_FRAMES + 2], ease[::-1])     # out as in, mirrored


def test_fresh_take_starts_after_its_seed_clip_and_a_continuation_with_its_seed(tiny_model):
    """A take from a training seed clip holds neither the clip nor the hand-off from it: it is as
    long as asked, starts over the origin, and none of its frames is a clip frame. A take from a
    seed motion (Continue) begins with that motion."""
    from dance_synth_addon.core import features
    fps, S = tiny_model.fps, tiny_model.seed_frames
    m = synth.generate("waltz", 4.0, seed=5, model=tiny_model)[0]
    assert m.frames == int(round(4.0 * fps)) and m.lead_in == 0
    assert np.allclose(m.root_pos[0, [0, 2]], 0.0)
    clips = tiny_model.seed_clips("waltz").astype(np.float64)
    clip_rot = np.concatenate([features.decode(tiny_model.skel, c)[0] for c in clips])
    same = np.abs(np.sum(m.local_rot[:, None] * clip_rot[None], -1)) > 1 - 1e-9      # (T, clips x S, J)
    assert not same.all(axis=-1).any()
    seed = clips[0].astype(np.float32)
    c = synth.generate("waltz", 4.0, seed=5, model=tiny_model, seed_motion=seed, foot_lock=False, dejitter=False)[0]
    assert c.frames == int(round(4.0 * fps)) and c.lead_in == S
    d_rot = features.decode(tiny_model.skel, seed.astype(np.float64))[0]
    assert np.allclose(np.abs(np.sum(c.local_rot[:S] * d_rot, -1)), 1.0, atol=1e-5)


def test_foot_lock_turns_a_foot_pointing_through_the_floor_smoothly():
    """A free foot that pitches through pointing straight down (40 to 140 degrees, 5 a frame) with
    its ankle low: its toes pass under the floor. Pitching the foot up kept the toes' horizontal
    direction, which flips from front to back as they pass under the ankle (121 degrees in a frame,
    rumba); the foot rises with its leg instead, keeping its turn."""
    T = 21
    skel, rot, root = standing(T)
    i = skel.index
    root[:, 1] = skel.rest_hips_height()
    rot[:, i["LeftFoot"]] = quat.from_axis_angle(np.broadcast_to([1.0, 0.0, 0.0], (T, 3)),
                                                 np.radians(np.linspace(40.0, 140.0, T)))
    contacts = np.zeros((T, 2))

    def foot(r):
        p, g = fk(skel, r, root)
        tip = p[:, i["LeftToe"]] + quat.rotate(g[:, i["LeftToe"]], np.broadcast_to(skel.tips["LeftToe"], (T, 3)))
        d = p[:, i["LeftToe"]] - p[:, i["LeftFoot"]]
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        turn = np.degrees(np.arccos(np.clip(np.sum(d[1:] * d[:-1], -1), -1.0, 1.0)))
        return np.minimum(p[:, i["LeftToe"], 1], tip[:, 1]).min(), turn.max()

    low0, turn0 = foot(rot)
    low, turn = foot(footlock.lock_feet(skel, rot, root, contacts))
    print(f"lowest toe {100 * low0:.1f} -> {100 * low:.1f} cm, largest foot turn {turn0:.1f} -> {turn:.1f} deg a frame")
    assert low0 < -0.05 and low > footlock.SWING_CLEARANCE - 1e-3
    assert turn < turn0 + 1.0


def _largest_bone_turn(skel, pos):
    """Degrees: the largest turn of any bone's direction between two frames."""
    worst = 0.0
    for j, p in enumerate(skel.parents):
        if p >= 0:
            b = pos[:, j] - pos[:, p]
            b /= np.linalg.norm(b, axis=-1, keepdims=True)
            worst = max(worst, float(np.degrees(np.arccos(np.clip(np.sum(b[1:] * b[:-1], -1), -1.0, 1.0))).max()))
    return worst


def test_foot_lock_keeps_the_thigh_when_a_folded_knee_passes_180_degrees():
    """A generated modern take (40 frames of it, tests/data/modern_kick_take.npz, as sampled with the
    lock off): the right foot leaves a contact into a high kick, its knee folding past 180 degrees
    with the ankle 7 cm from the hip. Choosing the knee's solution by its bend alone kept the one
    whose thigh points the other way: the thigh turned 152 degrees in a frame. The lock adds no
    turn to the take's own."""
    z = np.load(os.path.join(os.path.dirname(__file__), "data", "modern_kick_take.npz"))
    skel = Skeleton.default()
    own = _largest_bone_turn(skel, fk(skel, z["local_rot"], z["root_pos"])[0])
    locked = footlock.lock_feet(skel, z["local_rot"], z["root_pos"], z["contacts"])
    got = _largest_bone_turn(skel, fk(skel, locked, z["root_pos"])[0])
    print(f"largest bone turn: the take's own {own:.1f}, locked {got:.1f} deg a frame")
    assert got < own + 1.0


@pytest.mark.parametrize("pin", [1.0, 0.5, 0.0])
def test_foot_lock_pin_strength_leaves_that_share_of_the_glide(pin):
    """A contact foot the body drags 0.3 m: pin 1 holds its ball, pin 0.5 lets it glide half as far
    as it would unlocked, pin 0 not at all less; the foot stays on the floor in every case."""
    T = 60
    skel, rot, root = standing(T)
    root[:, 1] = skel.rest_hips_height() - 0.02      # knees a little bent: every pin reachable
    root[:, 2] = np.linspace(0, 0.3, T)
    contacts = np.zeros((T, 2))
    contacts[5:55] = 1.0
    i = skel.index["LeftToe"]
    p0 = fk(skel, rot, root)[0][:, i]
    p = fk(skel, footlock.lock_feet(skel, rot, root, contacts, pin=pin), root)[0][:, i]
    glide0 = np.ptp(p0[10:50, 2])
    glide = np.ptp(p[10:50, 2])
    print(f"pin {pin}: ball glides {100 * glide:.1f} cm (unlocked {100 * glide0:.1f} cm)")
    np.testing.assert_allclose(glide, (1.0 - pin) * glide0, atol=2e-3)
    assert np.abs(p[10:50, 1] - p[10:50, 1].mean()).max() < 1e-3


def _melody_level_frames(model, levels):
    """Normalised feature frames (T, D) whose melody joints' velocity features sum to `levels` (m/s)."""
    from dance_synth_addon.core import features
    sp = features.melody_speed_index(model.skel)
    X = np.zeros((len(levels), model.D), np.float32)
    v = np.zeros((len(levels),) + sp.shape)
    v[..., 0] = np.asarray(levels)[:, None] / sp.shape[0]
    X[:, sp.ravel()] = ((v.reshape(len(levels), -1) - model.mean[sp.ravel()]) / model.std[sp.ravel()])
    return X


def test_still_start_is_half_way_into_the_first_still_window(tiny_model):
    """Moving at the style's mean + 1 std for 10 s, at mean - 2 std for 10 s, moving again: the
    5 s mean over frames e .. e + 149 first falls under mean - 1.2 std at e = 261, so the take
    stands still from 261 + 75 = 336 on; not after frame 600, nor under -3 std."""
    st = tiny_model.melody_stats["waltz"]
    lv = np.concatenate([np.full(300, st["mean"] + st["std"]), np.full(300, st["mean"] - 2 * st["std"]),
                         np.full(300, st["mean"] + st["std"])])
    X = _melody_level_frames(tiny_model, lv)
    assert synth.still_start(tiny_model, "waltz", X, 0, z=-1.2) == 336
    assert synth.still_start(tiny_model, "waltz", X, 600, z=-1.2) is None
    assert synth.still_start(tiny_model, "waltz", X, 0, z=-3.0) is None
    assert synth.still_start(tiny_model, "waltz", X[:100], 0, z=-1.2) is None     # shorter than a window
    assert control.melody_level(tiny_model, X[:0]).shape == (0,)
    np.testing.assert_allclose(control.melody_level(tiny_model, X), lv, rtol=1e-5)


def test_a_still_random_take_goes_on_afresh_with_pose_and_velocity_continuous():
    """The bundled model told that every window stands still (still_z over the mean): the take
    goes on as a fresh one from its join, the same dance every time; at each join the root and
    every joint's rotation move on with the velocity they had (inertialized), not with a jump."""
    model = synth.load_model()
    model.still_z = {"waltz": 5.0}
    kw = dict(model=model, keep_on_stage=False, foot_lock=False, dejitter=False)   # the steps after the joins
    a = synth.generate("waltz", 12.0, seed=2, **kw)[0]
    b = synth.generate("waltz", 12.0, seed=2, **kw)[0]
    off = synth.generate("waltz", 12.0, seed=2, keep_moving=False, **kw)[0]
    joins = [int(round(t * a.fps)) for t in a.info["fresh_from_s"]]
    assert joins and "fresh_from_s" not in off.info
    assert np.array_equal(a.local_rot, b.local_rot) and np.array_equal(a.root_pos, b.root_pos)
    j = joins[0]
    assert np.allclose(a.local_rot[:j], off.local_rot[:j], atol=1e-6)           # the same take up to the join
    assert not np.allclose(a.local_rot[j + 30:], off.local_rot[j + 30:], atol=1e-2)
    for j in joins:
        np.testing.assert_allclose(a.root_pos[j] - a.root_pos[j - 1], a.root_pos[j - 1] - a.root_pos[j - 2], atol=1e-9)
        w0 = quat.log(quat.mul(a.local_rot[j - 1], quat.inv(a.local_rot[j - 2])))
        w1 = quat.log(quat.mul(a.local_rot[j], quat.inv(a.local_rot[j - 1])))
        np.testing.assert_allclose(w1, w0, atol=1e-6)
    model.still_z = {}
    assert "fresh_from_s" not in synth.generate("waltz", 12.0, seed=2, **kw)[0].info   # a style not calibrated to


def test_cli_reports_where_a_random_take_went_on_afresh_and_as_sampled_keeps_it(tmp_path):
    """The bundled weights with the still level at the style's mean (any window slower than the
    mean is still): the CLI writes the join times and the take's seam draws; --as-sampled makes
    neither."""
    from dance_synth_addon.core import cli
    t, meta = weights.load(weights.DEFAULT_PATH)
    meta["sampling"]["still_z"] = {"waltz": 0.0}
    w = str(tmp_path / "w.npz")
    weights.save(w, t, meta)
    for extra, joined in (([], True), (["--as-sampled"], False)):
        out, js = tmp_path / "t.bvh", tmp_path / "s.json"
        assert cli.main(["generate", "--style", "waltz", "--seconds", "12", "--seed", "2", "--weights", w,
                         "--out", str(out), "--json", str(js)] + extra) == 0
        take = json.loads(js.read_text())["takes"][0]
        fresh = take["fresh_from_s"]
        assert bool(fresh) == joined and all(0 < x < 12 for x in fresh)
        assert bool(take["seam_draws"]) == joined          # --as-sampled: no start drawn again either


def test_a_take_whose_start_pops_is_drawn_again_and_the_calmest_start_kept(tiny_model, monkeypatch):
    """Clean Start: with the bound at 0 every draw pops, so a fresh take is drawn 1 + REDRAWS times
    and keeps the draw with the lowest seam ratio (recomputed here from the kept motion); a draw
    under the bound ends the redraws; a take alone is the same dance as in its batch; draw 0 is
    the take as sampled (clean_start off); continuations and takes too short to have a p99 after
    their first 1.5 s are never redrawn."""
    from dance_synth_addon.core import seam
    as_sampled = synth.generate("waltz", 6.0, seed=3, takes=2, model=tiny_model, clean_start=False)
    assert all("seam_draws" not in m.info for m in as_sampled)
    monkeypatch.setattr(seam, "SEAM_BOUND", 0.0)
    batch = synth.generate("waltz", 6.0, seed=3, takes=2, model=tiny_model)
    for m, plain in zip(batch, as_sampled):
        draws = m.info["seam_draws"]
        assert len(draws) == 1 + synth.REDRAWS and m.info["kept_draw"] == int(np.argmin(draws))
        ratio = seam.seam_ratio(fk(tiny_model.skel, m.local_rot, m.root_pos)[0], tiny_model.fps)
        assert np.isclose(ratio, min(draws), atol=1e-3)
        assert np.isclose(draws[0], seam.seam_ratio(fk(tiny_model.skel, plain.local_rot, plain.root_pos)[0],
                                                    tiny_model.fps), atol=1e-3)
        assert np.array_equal(m.local_rot, plain.local_rot) == (m.info["kept_draw"] == 0)
    alone = synth.generate("waltz", 6.0, seed=3, takes=2, take=2, model=tiny_model)[0]
    assert np.array_equal(alone.local_rot, batch[1].local_rot) and alone.info["seam_draws"] == batch[1].info["seam_draws"]
    monkeypatch.setattr(seam, "SEAM_BOUND", 1e9)
    once = synth.generate("waltz", 6.0, seed=3, model=tiny_model)[0]
    assert len(once.info["seam_draws"]) == 1 and np.array_equal(once.local_rot, as_sampled[0].local_rot)
    monkeypatch.setattr(seam, "SEAM_BOUND", 0.0)
    short = synth.generate("waltz", 4.0, seed=3, model=tiny_model)[0]
    seed = tiny_model.seed_clips("waltz")[0].astype(np.float32)
    cont = synth.generate("waltz", 6.0, seed=3, model=tiny_model, seed_motion=seed)[0]
    assert "seam_draws" not in short.info and "seam_draws" not in cont.info


def test_rederived_features_are_what_encode_gives_the_two_frames():
    """features.rederive on each pair of frames of an encoded motion gives back its angvel, pos and
    vel features (encode, over the whole motion, is the reference), for one frame or a batch."""
    from dance_synth_addon.core import features
    rng = np.random.default_rng(4)
    skel = Skeleton.default()
    T, J = 40, len(skel.names)
    w = np.cumsum(rng.normal(scale=0.05, size=(T, J, 3)), axis=0)        # a wandering pose
    rot = quat.exp(w)
    root = np.cumsum(rng.normal(scale=0.02, size=(T, 3)), axis=0) + np.array([0.0, 0.9, 0.0])
    rot[:, 0] = quat.mul(quat.from_yaw(np.linspace(0, 2.5, T)), rot[:, 0])   # and it turns
    x = features.encode(skel, rot, root, 30.0)
    y = features.rederive(skel, x[:-1], x[1:], 30.0)
    assert np.allclose(y, x[1:], atol=1e-9)
    one = features.rederive(skel, x[10], x[11] + np.eye(x.shape[1])[features.layout(J)["vel"][0]], 30.0)
    assert np.allclose(one, x[11], atol=1e-9)      # a sampled velocity off its rotations is put back
    # its positions (rotation matrices, for speed) are fk()'s
    q = quat.normalize(rng.normal(size=(7, J, 4)))
    p = rng.normal(size=(7, 3))
    assert np.allclose(features._positions(skel, q, p), fk(skel, q, p)[0], atol=1e-12)


def test_reread_styles_sample_at_their_temperature_with_consistent_features(tiny_model):
    """A style the weights name in reread_temperature: its sampled frames' angvel / pos / vel are
    their rotations' (features.rederive of the frame before), at that temperature times the
    setting's; reread off, or another style, is sampled as drawn."""
    from dance_synth_addon.core import features, sampling
    model = tiny_model
    saved = dict(model.reread_temperature)
    try:
        model.reread_temperature = {"waltz": 0.5}
        S, T = model.seed_frames, 60
        runs = {}
        for key, st in (("reread", sampling.Settings()), ("off", sampling.Settings(reread=False)),
                        ("half", sampling.Settings(reread=False, temperature=0.5))):
            X = np.zeros((1, T, model.D), np.float32)
            X[:, :S] = (model.seed_clips("waltz")[0] - model.mean) / model.std
            runs[key] = sampling.run(sampling.sample_frames(model, "waltz", X, None, [np.random.default_rng(3)], st))
        feats = runs["reread"][0].astype(np.float64) * model.std + model.mean
        want = features.rederive(model.skel, feats[S:-1], feats[S + 1:], model.fps)
        assert np.allclose(feats[S + 1:], want, atol=1e-3)                # float32 frames
        off = runs["off"][0].astype(np.float64) * model.std + model.mean
        assert not np.allclose(off[S + 1:], features.rederive(model.skel, off[S:-1], off[S + 1:], model.fps), atol=1e-3)
        # the first sampled frame is drawn at the reread temperature: the same as 'half' before re-deriving
        lay = features.layout(len(model.skel.names))
        a, b = lay["rot"]
        assert np.allclose(runs["reread"][0, S, a:b], runs["half"][0, S, a:b], atol=1e-5)
        assert not np.allclose(runs["off"][0, S, a:b], runs["half"][0, S, a:b], atol=1e-5)
    finally:
        model.reread_temperature = saved
