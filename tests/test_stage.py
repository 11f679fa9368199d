"""core/stage.py: a take's hips kept within its style's radius by easing its slow wandering, its steps kept."""
import json

import numpy as np

from dance_synth_addon.core import footlock, stage, synth, weights
from dance_synth_addon.core.skeleton import fk

FPS = 30.0


def _drifting_root(seconds=60.0, drift=0.15, step=0.3):
    """A root walking away at `drift` m/s with 1 Hz back-and-forth steps of `step` m on top."""
    t = np.arange(int(seconds * FPS)) / FPS
    root = np.zeros((len(t), 3))
    root[:, 0] = drift * t + step * np.sin(2 * np.pi * t)
    root[:, 1] = 0.9
    root[:, 2] = 0.5 * drift * t
    return root


def _farthest(root):
    xz = root[:, [0, 2]]
    return float(np.linalg.norm(xz - xz[0], axis=-1).max())


def test_hips_stay_in_the_radius_and_steps_are_kept():
    root = _drifting_root()
    assert _farthest(root) > 4.0
    out = stage.keep_on_stage(root, FPS, radius=1.5)
    assert _farthest(out) <= 1.5
    assert np.array_equal(out[:, 1], root[:, 1])                        # height untouched
    assert np.array_equal(out[0], root[0])                              # a continuation joins there
    shift = out - root
    # the correction is slow: no faster than the drift it removes (+10 %: the allowance narrows
    # where the smoothing lags the path's ends), no 1 Hz step content
    speed = np.linalg.norm(np.diff(shift[:, [0, 2]], axis=0), axis=-1) * FPS
    assert speed.max() <= 0.15 * np.hypot(1, 0.5) * 1.1
    accel = np.diff(shift[:, [0, 2]], 2, axis=0) * FPS ** 2           # the 1 Hz steps: 11.8 m/s^2
    assert np.abs(accel).max() < 0.05


def test_a_fast_start_does_not_move_the_first_frame():
    """A take setting off at 1 m/s: its slow part (smoothed) starts about a metre from its first
    frame, which must still stay where it is."""
    t = np.arange(int(30 * FPS)) / FPS
    root = np.zeros((len(t), 3))
    root[:, 0] = np.where(t < 2.0, t, 2.0 + 0.2 * (t - 2.0))
    root[:, 1] = 0.9
    out = stage.keep_on_stage(root, FPS, radius=2.6)
    assert np.linalg.norm(stage.slow_path(root[:, [0, 2]], FPS)[0] - root[0, [0, 2]]) > 0.4
    assert not np.allclose(out, root) and np.array_equal(out[0], root[0])
    assert _farthest(out) <= 2.6


def test_longer_steps_keep_the_slow_part_further_in():
    """The radius bounds the hips, so the slow part's allowance is what the steps leave of it."""
    outs = [stage.keep_on_stage(_drifting_root(step=step), FPS, radius=1.5) for step in (0.1, 0.3, 0.6)]
    slow = [stage.slow_travel(o[:, [0, 2]], FPS) for o in outs]
    assert slow[0] > slow[1] > slow[2]
    assert all(_farthest(o) <= 1.5 for o in outs)
    # steps longer than the whole radius: the slow part still wanders, eased into its floor share
    # (to the knee of it at worst), and the steps stay
    wide = stage.keep_on_stage(_drifting_root(step=2.0), FPS, radius=1.5)
    assert stage.slow_travel(wide[:, [0, 2]], FPS) >= stage.KNEE * stage.FLOOR * 1.5
    assert np.isfinite(wide).all()


def test_a_take_inside_half_the_radius_is_unchanged():
    root = _drifting_root(seconds=10.0, drift=0.05)                    # slow path 0.56 m from the start
    assert np.array_equal(stage.keep_on_stage(root, FPS, radius=2.0), root)
    assert stage.keep_on_stage(root, FPS, radius=None) is root


def test_ease_is_continuous_monotone_and_bounded():
    r = np.linspace(0, 50, 5001)
    e = stage.ease(r, 2.0)
    assert np.all(np.diff(e) >= 0) and e.max() <= 2.0
    assert np.allclose(e[r <= 1.0], r[r <= 1.0])
    slope = np.diff(e) / np.diff(r)
    assert np.abs(np.diff(slope)).max() < 1e-2                           # no kink at the knee


def _with_salsa_radius(weights_path, radius):
    """The tiny model with a stage radius for salsa in its meta."""
    t, meta = weights.load(weights_path)
    meta = json.loads(json.dumps(meta))
    meta["sampling"] = {"stage_radius": {"salsa": radius}}
    return synth.Model(loaded=(t, meta))


def test_generated_take_keeps_its_stage_and_its_feet_locked(tiny_weights_path, tiny_model):
    small = _with_salsa_radius(tiny_weights_path, 0.5)
    free = synth.generate("salsa", 20.0, seed=2, model=tiny_model, foot_lock=False)[0]
    kept = synth.generate("salsa", 20.0, seed=2, model=small, foot_lock=False)[0]
    locked = synth.generate("salsa", 20.0, seed=2, model=small)[0]
    before = stage.slow_travel(free.root_pos[:, [0, 2]], FPS)
    assert before > 10.0                   # random tiny weights: a chaotic root, far wilder than a real take
    slow = stage.slow_path(kept.root_pos[:, [0, 2]], FPS)
    assert np.linalg.norm(slow - slow[0], axis=-1).max() <= 1.5 * 0.5   # within 1.5x the radius even so
    assert np.array_equal(kept.local_rot, free.local_rot)              # only the root path moves
    expect = footlock.lock_feet(small.skel, kept.local_rot, kept.root_pos, kept.contacts)
    assert np.allclose(locked.local_rot, expect, atol=1e-9)            # the lock runs on the kept path
    assert np.isfinite(fk(small.skel, locked.local_rot, locked.root_pos)[0]).all()


def test_free_travel_is_the_take_without_a_stage(tiny_weights_path, tiny_model):
    small = _with_salsa_radius(tiny_weights_path, 0.5)
    free = synth.generate("salsa", 10.0, seed=2, model=small, keep_on_stage=False)[0]
    unbounded = synth.generate("salsa", 10.0, seed=2, model=tiny_model)[0]
    kept = synth.generate("salsa", 10.0, seed=2, model=small)[0]
    assert np.array_equal(free.root_pos, unbounded.root_pos) and np.array_equal(free.local_rot, unbounded.local_rot)
    assert not np.allclose(kept.root_pos, free.root_pos)


def test_free_travel_flag_on_the_command_line(tmp_path, tiny_weights_path):
    import os
    import subprocess
    import sys
    from conftest import ROOT
    out = tmp_path / "t.bvh"
    r = subprocess.run([sys.executable, "-m", "dance_synth_addon.core", "generate", "--style", "salsa", "--seconds", "3",
                        "--free-travel", "--out", str(out), "--weights", tiny_weights_path],
                       env=dict(os.environ, PYTHONPATH=ROOT), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert out.exists()
