"""Sampling noise: standard-normal draws per frame and take that vary smoothly over time."""
import numpy as np

from .errors import InputError

NOISE_CORRELATION = 0.9   # pole of the sampling-noise filter (see SmoothNoise)
NOISE_ORDER = 2           # 1: AR(1) noise; 2: two AR(1) stages in cascade (smoother second differences)
WHITE_CHUNK = 32          # frames of noise drawn and filtered at once (the filter costs ~N^2 per chunk)


class SmoothNoise:
    """Standard-normal draws per frame and take that vary smoothly over time.

    Order 1 is an AR(1) process e_t = rho e_{t-1} + sqrt(1 - rho^2) w_t. Order 2 filters white
    noise through two such poles in cascade, s1 = rho s1 + w, s2 = rho s2 + s1, scaled by
    sqrt((1 - rho^2)^3 / (1 + rho^2)) (the stationary variance of the double pole is
    (1 + rho^2) / (1 - rho^2)^3): still N(0, 1) per frame, but its frame-to-frame acceleration is
    far smaller, which is what makes joints jitter. Starts stationary after a burn-in.

    The filter runs WHITE_CHUNK frames at a time, in float64, as products with the filter's impulse
    responses over the chunk (_chunk_filters): two numpy calls per chunk instead of five per frame.
    """

    def __init__(self, rngs, dim, rho, order):
        if not 0.0 <= rho < 1.0:
            raise InputError(f"noise_correlation must be in [0, 1), got {rho}")
        if order not in (1, 2):
            raise InputError(f"noise order must be 1 or 2, got {order}")
        self.rngs, self.dim, self.rho, self.order = rngs, dim, float(rho), order
        self.b = np.sqrt(1.0 - rho ** 2)
        self.scale = np.sqrt((1.0 - rho ** 2) ** 3 / (1.0 + rho ** 2)) if order == 2 else 1.0
        self.A, self.a = _chunk_filters(self.rho, order, WHITE_CHUNK)
        K = len(rngs)
        # the filter's state after the last frame handed out: s1 (and s2), (K, dim) float64
        w0 = self._white(1)[0]
        self.s = [w0] if order == 1 else [w0 / self.b, w0 / self.b ** 2]   # stationary variances
        self._out, self._row = np.zeros((0, K, dim), np.float32), 0
        for _ in range(int(np.ceil(4.0 / max(1e-3, 1.0 - rho))) if order == 2 else 0):
            self.next()

    def _white(self, n):
        """The next n frames of white draws (n, K, dim) float64: one draw per take, the same numbers
        as n draws of one frame (a Generator's stream does not depend on how it is split)."""
        return np.stack([r.standard_normal((n, self.dim)) for r in self.rngs], axis=1)

    def _refill(self):
        N, K, dim = WHITE_CHUNK, len(self.rngs), self.dim
        w = self._white(N).reshape(N, K * dim)
        if self.order == 1:
            w *= self.b
        self._filter(w, np.concatenate([st.reshape(1, K * dim) for st in self.s], axis=0))

    def _filter(self, w, start):
        """The chunk from white draws w (n, K dim) and the stages' values `start` (order, K dim)
        before them: every stage's output over it, the state after it, its draws (a new array, so
        rows handed out stay as they were). n < WHITE_CHUNK: the rest of a chunk after a branching."""
        n, K, dim = len(w), len(self.rngs), self.dim
        out = self.A[-1][:n, :n] @ w + self.a[-1][:n] @ start
        if self.order == 2:
            self.s = [(self.A[0][n - 1, :n] @ w + self.a[0][n - 1] @ start).reshape(K, dim), out[-1].reshape(K, dim)]
        else:
            self.s = [out[-1].reshape(K, dim)]
        self._out = (out * self.scale).astype(np.float32).reshape(n, K, dim)
        self._row = 0
        self._w, self._start = w, start

    def copy_take(self, src):
        """Every take's noise goes on from take src's last draw, each with its own white draws from
        here on: candidates of one take branching again from the chosen one (core.beatpick)."""
        K, dim, r = len(self.rngs), self.dim, self._row
        if r == 0 or r >= len(self._out):     # between chunks: the state after the last draw is all there is
            self.s = [np.repeat(x[src:src + 1], K, axis=0) for x in self.s]
            return
        cols = slice(src * dim, (src + 1) * dim)
        # the stages' values at the last draw handed out, take src's, for every take
        m = len(self._w)            # the chunk's white rows (fewer after an earlier branching)
        at = [A[r - 1, :m] @ self._w[:, cols] + a[r - 1] @ self._start[:, cols] for A, a in zip(self.A, self.a)]
        self._filter(self._w[r:], np.concatenate([np.tile(x, K)[None] for x in at], axis=0))

    def next(self):
        """The next frame's draws (K, dim) float32: a row of the current chunk, handed out once (the
        caller may scale it in place); a new chunk is a new array, so earlier rows stay as they were."""
        if self._row >= self._out.shape[0]:
            self._refill()
        self._row += 1
        return self._out[self._row - 1]


def _chunk_filters(rho, order, n):
    """The filter of SmoothNoise over n frames as matrices: stage k's outputs (n, K dim) =
    A[k] @ white (n, K dim) + a[k] @ state (order, K dim), state = the stages' values before the chunk.
    Stage 1: s1_t = rho^(t+1) s1 + sum_j<=t rho^(t-j) w_j; stage 2 (s2 = rho s2 + s1):
    s2_t = rho^(t+1) s2 + (t+1) rho^(t+1) s1 + sum_j<=t (t-j+1) rho^(t-j) w_j."""
    t = np.arange(n)
    lag = t[:, None] - t[None, :]
    low = lag >= 0
    pw = np.where(low, rho ** np.maximum(lag, 0), 0.0)
    decay = rho ** (t + 1.0)
    A = [pw]
    a = [decay[:, None] * np.eye(1, order, 0)]
    if order == 2:
        A.append(np.where(low, (lag + 1.0) * pw, 0.0))
        a.append(np.stack([(t + 1.0) * decay, decay], axis=1))
    return A, a

