"""Beat picking: a melody-driven take sampled as a few candidates that branch from one another,
keeping, every SEGMENT_S, the candidate that is on the beat and on its melody line.

Each candidate follows the same melody line with its own noise. Every SEGMENT_S the one whose
latest stretch scores best is kept, and every candidate goes on from it (the network's state,
the noise filter and the control loop copied: core.tclstm copy_take, core.noise copy_take). The
score: its motion beats (the local minima of the mean joint speed of the positions its rotations
give, as Bailando's beat-alignment score reads them) near the music's beats and away from the
points half a beat off, less MELODY_WEIGHT times its melody line's squared error. Every frame is
still sampled from the model at its own time, so the pick does not shift the dance against its
control as the warp does (core.beatsync nudges the kept take after it).

Measured (benchmarks/beats.py, 12 seeds, with the nudge after it): BAS minus its off-beat control
+0.11..+0.24 per style against +0.05..+0.18 for the nudge alone; melody r -0.05..+0.03 against
the take with Beat Sync off (the nudge alone: -0.04..-0.07). Picking on the beats alone costs
melody r like the nudge; the melody term wins it back, and at twice this weight costs FID_k.
Picking whole takes would not do: the best of 4 whole takes lands 0.02 more beats than one take.
"""
import numpy as np

from . import beatsync, features, melody
from .errors import InputError
from .skeleton import MELODY_JOINTS, fk

CANDIDATES = 4            # candidates per take (batch rows sampled side by side)
MELODY_WEIGHT = 1.0       # a stretch's mean squared melody error (style stds) per beat it spans, against
#                           one beat on the beat: at 2 the picks cost FID_k (salsa x1.32, cha-cha x1.16)
SEGMENT_S = 0.67          # how often the best candidate is picked
BAS_SIGMA_S = 3.0 / 60.0  # Bailando's beat-alignment sigma (training/evaluate.py BAS_SIGMA_S)
MARGIN_FRAMES = 4         # a minimum this close to the sampled end is not settled yet: its beat waits
MAX_CANDIDATES = 16


def check(candidates, melody_weight):
    """Settings.beat_candidates and beat_pick_melody as a user may give them."""
    if isinstance(candidates, bool) or not isinstance(candidates, (int, np.integer)) or not 1 <= candidates <= MAX_CANDIDATES:
        raise InputError(f"beat candidates must be an integer from 1 to {MAX_CANDIDATES}, got {candidates!r}")
    if not np.isfinite(melody_weight) or melody_weight < 0:
        raise InputError(f"the beat pick's melody weight must be >= 0, got {melody_weight!r}")


class BeatPick:
    """Picks among the candidate rows of one take (sample_frames calls it as it samples).

    beat_times: the music's beats (s, on the sampled clock: frame t at t / fps); start: the first
    frame the take keeps (the seed clip and warm-up before it are not scored)."""

    def __init__(self, model, beat_times, start, candidates=CANDIDATES, segment_s=SEGMENT_S, target=None,
                 style=None, melody_weight=0.0, beat_weight=1.0):
        self.fps = model.fps
        self.beats = np.sort(np.asarray(beat_times, np.float64))
        half = np.diff(self.beats) / 2.0
        self.off = self.beats[:-1] + half          # half way between beats: the off-beat
        self.interval = float(np.median(np.diff(self.beats))) if len(self.beats) > 1 else 0.5
        self.candidates = int(candidates)
        self.every = max(1, int(round(segment_s * model.fps)))
        self.start = int(start)
        self.skel = model.skel
        self.std, self.mean = model.std.astype(np.float64), model.mean.astype(np.float64)
        self.target = None if target is None else np.asarray(target, np.float64)
        self.joints = model.skel.idx(MELODY_JOINTS)
        self.melody_std = float(model.melody_stats[style]["std"]) if style is not None else 1.0
        self.melody_weight, self.beat_weight = float(melody_weight), float(beat_weight)
        self.scored_to = self.start / self.fps     # beats up to here are decided
        self.picks = []

    def due(self, t):
        """Frame t (just sampled) ends a stretch."""
        return t >= self.start + self.every and (t - self.start) % self.every == 0

    def _motion_beats(self, X, lo, hi):
        """Per candidate, (motion beat times (s), melody line) of frames lo..hi of X (K, T, D), from
        the joint positions its rotations and root give (the sampled velocity features claim other
        speeds)."""
        rots, roots = zip(*[features.decode(self.skel, x.astype(np.float64) * self.std + self.mean)[:2]
                            for x in X[:, lo - 1:hi + 1]])
        pos = fk(self.skel, np.stack(rots), np.stack(roots))[0]      # all candidates in one call
        return [(beatsync.motion_beats(p, self.fps, first_frame=lo - 1),
                 melody.dance_melody_line(p, self.fps, self.joints)[1:]) for p in pos]

    def scores(self, X, t, final=False):
        """Per candidate, the beats scored since the last pick: sum over the music beats of
        g(distance to the nearest motion beat) minus the same at the off-beats, g Gaussian (BAS)."""
        upto = t / self.fps if final else (t - MARGIN_FRAMES) / self.fps
        lo = max(1, int(self.scored_to * self.fps) - 2 * self.every)
        cands = self._motion_beats(X, lo, t)
        on = self.beats[(self.beats > self.scored_to) & (self.beats <= upto)]
        off = self.off[(self.off > self.scored_to) & (self.off <= upto)]
        out = np.zeros(len(cands))
        for k, (mb, _) in enumerate(cands):
            mb = mb if final else mb[mb <= (t - 2) / self.fps]     # the last minima are not settled
            for ts, sign in ((on, 1.0), (off, -1.0)):
                if len(ts) and len(mb):
                    d = np.abs(mb[None, :] - ts[:, None]).min(axis=1)
                    out[k] += self.beat_weight * sign * float(np.exp(-0.5 * (d / BAS_SIGMA_S) ** 2).sum())
        if self.melody_weight > 0 and self.target is not None:
            a, b = int(round(self.scored_to * self.fps)), int(round(upto * self.fps))
            if b > a:
                span = (b - a) / self.fps / self.interval
                want = self.target[a:b + 1]
                for k, (_, ln) in enumerate(cands):
                    got = ln[a - lo:b + 1 - lo]
                    # per beat the stretch spans, so a stretch without beats still follows the line
                    out[k] -= self.melody_weight * float(np.mean(((got - want) / self.melody_std) ** 2)) * span
        self.scored_to = max(self.scored_to, upto)
        return out

    def choose(self, X, t, final=False):
        """The candidate to go on from after frame t (ties: the lowest row)."""
        j = int(np.argmax(self.scores(X, t, final)))
        self.picks.append(j)
        return j
