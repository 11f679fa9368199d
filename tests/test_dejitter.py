"""core/dejitter.py: the Gaussian against scipy's, the predicted jitter share against the share of
the motion actually smoothed, and the filter on a take (seed frames kept, only what is over the
target smoothed)."""
import numpy as np
import pytest

from dance_synth_addon.core import dejitter, melody, quat, synth
from dance_synth_addon.core.skeleton import Skeleton, fk

scipy_ndimage = pytest.importorskip("scipy.ndimage", reason="scipy is the reference filter")
FPS = 30.0


def jittery_take(T=600, amp_deg=3.0, seed=0):
    """A slow sway of every joint with a 10 Hz tremor on top (the band the filter is for)."""
    skel = Skeleton.default()
    J = len(skel.names)
    rng = np.random.default_rng(seed)
    t = np.arange(T) / FPS
    axes = rng.normal(size=(J, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    slow = np.radians(20.0) * np.sin(2 * np.pi * 0.8 * t[:, None] + rng.uniform(0, 6, J))
    fast = np.radians(amp_deg) * np.sin(2 * np.pi * 10.0 * t[:, None] + rng.uniform(0, 6, J))
    rot = quat.from_axis_angle(np.broadcast_to(axes, (T, J, 3)), slow + fast)
    root = np.stack([0.3 * np.sin(t), 0.9 + 0.02 * np.sin(3 * t), 0.2 * t], axis=1)
    return skel, rot, root


def test_gaussian_is_scipys():
    x = np.random.default_rng(1).normal(size=(200, 3))
    for sigma in (0.4, 1.0, 1.5):
        ref = scipy_ndimage.gaussian_filter1d(x, sigma, axis=0, mode="nearest", truncate=4.0)
        assert np.allclose(melody.gaussian_smooth(x, sigma), ref, atol=1e-3)


def test_predicted_share_matches_the_smoothed_motion():
    skel, rot, root = jittery_take()
    pos = fk(skel, rot, root)[0]
    f, P = dejitter.velocity_spectrum(pos, FPS)
    for sigma in (0.5, 1.0):
        r2, root2 = dejitter.smooth(rot, root, 0, sigma)
        measured = dejitter.jitter_share(fk(skel, r2, root2)[0], FPS)
        predicted = dejitter.band_share(f, P, FPS, sigma)
        assert abs(predicted - measured) < 0.15 * measured


def test_filter_brings_a_take_down_to_its_target_and_keeps_the_seed():
    skel, rot, root = jittery_take()
    S = 30
    before = dejitter.jitter_share(fk(skel, rot, root)[0][S:], FPS)
    target = before / 5.0
    r2, root2, sigma = dejitter.dejitter(skel, rot, root, FPS, S, target)
    after = dejitter.jitter_share(fk(skel, r2, root2)[0][S:], FPS)
    assert 0 < sigma <= dejitter.MAX_SIGMA and after < 1.2 * target
    assert np.allclose(np.abs(np.sum(r2[:S] * quat.continuity(rot, axis=0)[:S], -1)), 1.0) and np.allclose(root2[:S], root[:S])
    r3, root3, sigma3 = dejitter.dejitter(skel, rot, root, FPS, S, before * 2.0)     # already under
    assert sigma3 == 0.0 and np.allclose(root3, root)


def test_generate_filters_with_the_weights_share_and_not_without(tiny_model):
    style = "waltz"
    off = synth.generate(style, 10.0, seed=2, model=tiny_model, dejitter=False)[0]
    share = dejitter.jitter_share(fk(tiny_model.skel, off.local_rot, off.root_pos)[0][30:], tiny_model.fps)
    tiny_model.jitter_share[style] = share / 4.0
    try:
        on = synth.generate(style, 10.0, seed=2, model=tiny_model)[0]
    finally:
        del tiny_model.jitter_share[style]
    assert on.info["jitter_sigma"] > 0
    assert dejitter.jitter_share(fk(tiny_model.skel, on.local_rot, on.root_pos)[0][30:], tiny_model.fps) < share
