"""Beat picking (core.beatpick): candidates of a take that branch from the chosen one. The network's
and the noise's branching checked against independent references (a take run alone; the noise
recurrence frame by frame), the choice against motions built with their beats known."""
import numpy as np
import pytest
from conftest import smooth_noise_reference

from dance_synth_addon.core import beatpick, beats, features, noise, quat, synth
from dance_synth_addon.core.errors import InputError


def test_network_rows_go_on_from_the_copied_take(tiny_model):
    """After copy_take(src), every row steps exactly as row src does, and row src goes on as the
    same take run alone (batch 1) with its own history."""
    net, D = tiny_model.net, tiny_model.D
    rng = np.random.default_rng(0)
    cond = net.cond_terms(np.zeros(net.cond_dim, np.float32))[None]
    split, T = 45, 140            # more than the encoder's receptive field after the copy
    xs = [rng.standard_normal((3, D)).astype(np.float32) for _ in range(split)]
    xs += [np.repeat(rng.standard_normal((1, D)).astype(np.float32), 3, 0) for _ in range(T - split)]

    def run(B, rows, copy_at=None):
        s, out = net.init_state(B), []
        for t, x in enumerate(xs):
            if t == copy_at:
                net.copy_take(s, 1)
            out.append(net.step(s, x[rows], cond)[0].copy())
        return np.array(out)
    got = run(3, slice(0, 3), copy_at=split)
    alone = run(1, slice(1, 2))
    assert np.abs(got[split:] - got[split:, 1:2]).max() == 0.0
    assert np.abs(got[:, 1] - alone[:, 0]).max() < 1e-4
    assert np.abs(got[split - 1, 0] - got[split - 1, 1]).max() > 0.1     # they did differ before


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("at", [5, 24, 32, 41])
def test_noise_branches_as_the_recurrence_does(order, at):
    """Branching the noise at frame `at`, then 3 frames later again (mid-chunk and on chunk ends:
    order 1's chunks end at 32, 64, .., order 2's at 24, 56, .. after its 40-draw burn-in)
    gives what the recurrence gives frame by frame when every take's filter state is set to take
    1's there: each goes on with its own white draws."""
    rho, dim, n, K = 0.9, 5, 3 * noise.WHITE_CHUNK, 3
    src = noise.SmoothNoise([np.random.default_rng([9, k]) for k in range(K)], dim, rho, order)
    got = []
    for i in range(n):
        if i in (at, at + 3):
            src.copy_take(1)
        got.append(src.next().copy())
    got = np.stack(got)
    want = smooth_noise_reference([[9, k] for k in range(K)], dim, rho, order, n, branch_at=(at, at + 3))
    assert np.abs(got - want).max() < 1e-5


def _stepping(model, beat_times, seconds, offbeat=False):
    """Normalised feature frames (T, D) of a body whose arms and legs swing and stop: the mean
    joint speed falls to a minimum on each beat (or half way between them)."""
    T = int(seconds * model.fps)
    t = np.arange(T) / model.fps
    period = np.median(np.diff(beat_times))
    phase = (t - beat_times[0]) / period + (0.5 if offbeat else 0.0)
    # out over one beat, back over the next, with speed 1 - cos(2 pi phase): still only on the beats
    u = np.mod(phase, 2.0)
    F = lambda x: x - np.sin(2 * np.pi * x) / (2 * np.pi)     # noqa: E731
    angle = 0.8 * np.where(u < 1.0, F(u), F(1.0) - F(u - 1.0))
    skel = model.skel
    rot = np.tile(quat.identity(), (T, len(skel.names), 1))
    for name, sign in (("LeftArm", 1), ("RightArm", -1), ("LeftUpLeg", 1), ("RightUpLeg", -1)):
        rot[:, skel.index[name]] = quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), sign * angle)
    root = np.zeros((T, 3))
    root[:, 1] = skel.rest_hips_height()
    f = features.encode(skel, rot, root, model.fps)
    return ((f - model.mean) / model.std).astype(np.float32)


def test_the_candidate_on_the_beat_is_chosen(tiny_model):
    times = beats.grid(100.0, 12.0).times
    on, off = _stepping(tiny_model, times, 12.0), _stepping(tiny_model, times, 12.0, offbeat=True)
    pick = beatpick.BeatPick(tiny_model, times, start=30)
    X = np.stack([off, on])
    t = 30 + 4 * pick.every
    assert pick.choose(X, t) == 1
    pick = beatpick.BeatPick(tiny_model, times, start=30)
    assert pick.choose(np.stack([on, off]), t) == 0


def test_picked_takes_are_reproducible_and_alone_equal_their_batch(tiny_model):
    grid = beats.grid(110.0, 8.0).times
    line = np.sin(np.arange(240) / 15.0)
    kw = dict(seed=4, model=tiny_model, beats=grid, beat_sync=1.0, melody=line)
    a = synth.generate("waltz", 8.0, takes=2, **kw)
    b = synth.generate("waltz", 8.0, take=2, **kw)[0]
    c = synth.generate("waltz", 8.0, takes=2, **kw)
    assert np.array_equal(a[1].local_rot, b.local_rot) and np.array_equal(a[0].local_rot, c[0].local_rot)
    assert a[0].info["beat_candidates"] == beatpick.CANDIDATES
    one = synth.generate("waltz", 8.0, beat_candidates=1, **kw)[0]
    assert "beat_candidates" not in one.info and not np.array_equal(one.local_rot, a[0].local_rot)


def test_candidates_are_one_take_up_to_each_branch(tiny_model):
    """_branch copies only the frames since the last branch (a whole-history copy made long takes
    quadratic): at every pick the rows agree up to the one before, and the kept take is the row
    chosen last, frame for frame."""
    from dance_synth_addon.core import sampling, synth as synth_mod
    grid = beats.grid(110.0, 10.0).times
    line = np.sin(np.arange(300) / 15.0)
    seen = []

    class Watch(beatpick.BeatPick):
        def choose(self, X, t, final=False):
            prev = seen[-1][0] if seen else 0
            seen.append((t, bool(all(np.array_equal(X[0, :prev + 1], X[k, :prev + 1]) for k in range(len(X)))),
                         X.copy()))
            return super().choose(X, t, final)

    orig = synth_mod.beatpick.BeatPick
    synth_mod.beatpick.BeatPick = Watch
    try:
        m = synth.generate("waltz", 10.0, seed=3, model=tiny_model, beats=grid, beat_sync=1.0, melody=line,
                           settings=sampling.Settings(beat_sync=1.0, foot_lock=False, dejitter=False))[0]
    finally:
        synth_mod.beatpick.BeatPick = orig
    assert len(seen) > 5 and all(ok for _, ok, _ in seen)
    # the rows differ after the last branch (they are candidates), then the chosen one is kept
    t_last, _, X_last = seen[-1]
    assert not all(np.array_equal(X_last[0, seen[-2][0] + 1:], X_last[k, seen[-2][0] + 1:]) for k in range(len(X_last)))
    assert m.info["beat_picks"] == len(seen)


@pytest.mark.parametrize("bad", [0, 17, True, 2.5])
def test_beat_candidates_out_of_range_are_refused(tiny_model, bad):
    with pytest.raises(InputError, match="beat candidates"):
        synth.generate("waltz", 4.0, model=tiny_model, beat_candidates=bad)


def test_picked_melody_take_lands_more_beats(tiny_model):
    """On the tiny model, melody-driven takes picked among candidates put more motion beats on the
    grid (against the off-beats) than the same takes sampled alone, both nudged after; the summary
    names the candidates."""
    from dance_synth_addon.core import beatsync, cli
    from dance_synth_addon.core.skeleton import fk
    grid = beats.grid(110.0, 21.0).times
    off = grid + 0.5 * 60 / 110.0
    line = np.sin(np.arange(600) / 25.0) + 2.0

    def contrast(m):
        mb = beatsync.motion_beats(fk(m.skeleton, m.local_rot, m.root_pos)[0], m.fps)
        def bas(mu):
            mu = mu[(mu > 2) & (mu < 19)]
            return float(np.mean(np.exp(-np.abs(mu[:, None] - mb[None]).min(1) ** 2 / (2 * 0.05 ** 2))))
        return bas(grid) - bas(off)
    got = {k: [contrast(m) for m in synth.generate("waltz", 20.0, seed=5, takes=3, model=tiny_model, beats=grid,
                                                    beat_sync=1.0, melody=line, beat_candidates=k)] for k in (1, 4)}
    assert np.mean(got[4]) > np.mean(got[1]) + 0.05, got
    m = synth.generate("waltz", 4.0, seed=5, model=tiny_model, beats=grid, beat_sync=1.0, melody=line[:120])[0]
    assert cli.summary([m])[0]["beat_candidates"] == beatpick.CANDIDATES
