"""TC-LSTM inference in numpy, streaming: each new frame costs O(1) in the sequence length.

Every causal convolution keeps the products of its last inputs with all its taps (a ring of
(k-1)*d + 1 frames); the LSTM keeps (h, c). The dilated two-tap convs of all blocks share one
ring of max(dilation) slots, in which frame t finds every block's past-tap term already summed
(the slot is written d frames earlier), so one add joins them with the frame's control terms.
A block of dilation d >= 2 needs its input's past-tap product only d frames later, so it keeps
its last d inputs and multiplies them by the past tap together, once every d frames: that weight
is read 1/d as often (8 of the 10 blocks at the paper's dilations: 0.8 of 12.2 MB a frame less),
one product of d rows instead of d products of one.
Several takes run together as a batch (B). The torch twin is training/model.py;
tests/test_parity.py checks both agree, and that streaming equals the full-sequence evaluation
here (`forward_sequence`, which keeps the plain structure the folds below are checked against).

Speed (benchmarks/inference.py): a step is 25 matrix products (+ the deferred ones, 1.9 a frame on
average) over 11.4 MB of weights at the paper's widths, so it is bound by memory bandwidth, and
every other numpy call is overhead. Hence the weights are stored pre-arranged, with exact
power-of-two scalings and the biases folded where that saves a call:
- every logistic is computed as sigmoid(x) = (1 + tanh(x / 2)) / 2, the 1/2 inside folded into
  the weights that make x and the 1/2 outside into the weights that read the gate, so each gated
  unit costs one tanh;
- the residual biases reach the dilated convs only through linear maps, so they ride in the
  control terms (and in the ring's zero history, which must not see them);
- the skip, LSTM and head biases are weight rows read by a constant 1 in the input buffer;
- all buffers and their views are made once per batch (init_state), so a step allocates little;
  each block writes its successor's input buffer (input + residual), so the residual stream is
  never copied into the deferred blocks' rings;
- per-call overhead counts (about 105 calls a step): np.dot into a contiguous buffer is cheaper
  than np.matmul's ufunc dispatch, and an operation with a same-shape constant array cheaper than
  with a scalar, so the step uses those (the state holds the constants); outputs are positional
  except for np.maximum / np.minimum, where numpy 2.4 deprecates that.
"""
from collections import namedtuple

import numpy as np

# the step's ufuncs, bound once and given their output positionally (see the module docstring)
_dot, _add, _mul, _tanh, _max, _min = np.dot, np.add, np.multiply, np.tanh, np.maximum, np.minimum


class _Conv:
    """Causal conv: torch weight (out, in, k); output(t) = b + sum_i W[:, :, i] x(t - (k-1-i) d).

    `wall` (in, k*out) holds the taps by how far back they reach: block j of columns is the tap
    that reads x(t - j*d)."""

    def __init__(self, w, b, dilation, out_scale=None):
        w = np.asarray(w, np.float32)
        b = np.asarray(b, np.float32)
        if out_scale is not None:       # per output channel, exact powers of two
            w = w * out_scale[:, None, None]
            b = b * out_scale
        self.k, self.d = w.shape[2], dilation
        self.out = w.shape[0]
        self.span = (self.k - 1) * dilation + 1
        self.taps = np.ascontiguousarray(np.transpose(w, (2, 1, 0)))              # (k, in, out)
        self.wall = np.ascontiguousarray(np.concatenate(self.taps[::-1], axis=1))  # (in, k*out)
        self.b = b

    def full(self, x):
        """x (B, T, in) -> (B, T, out), zero history before t = 0."""
        B, T, _ = x.shape
        pad = np.concatenate([np.zeros((B, self.span - 1, x.shape[2]), x.dtype), x], axis=1)
        out = np.broadcast_to(self.b, (B, T, self.out)).copy()
        for i in range(self.k):
            s = i * self.d
            out += pad[:, s:s + T] @ self.taps[i]
        return out

    def new_ring(self, B):
        """Products of the last `span` inputs with all taps, zero history; with, per slot, the
        views of its tap blocks."""
        ring = np.zeros((self.span, B, self.k * self.out), np.float32)
        o = self.out
        views = [[ring[s][:, j * o:(j + 1) * o] for j in range(self.k)] for s in range(self.span)]
        return ring, views

    def step(self, ring_views, t, x, out):
        """x (B, in) at frame t -> output(t) written into out (B, out); ring_views from new_ring."""
        ring, views = ring_views
        s = self.span
        _dot(x, self.wall, ring[t % s])
        _add(views[t % s][0], self.b, out)
        for j in range(1, self.k):
            _add(out, views[(t - j * self.d) % s][j], out)
        return out


def _dot_t(a, b_t, out):
    """out[...] = a @ b from b's transpose b_t, for a batch of takes (a, out: rows of wider buffers,
    which np.dot cannot write into; np.matmul there runs without BLAS). OpenBLAS multiplies a few
    rows by a big matrix 2-4x faster as b_t @ a.T than as a @ b (4 takes, the LSTM's (770, 1024):
    0.24-0.36 against 0.98 ms), which packs b first."""
    out[...] = np.dot(b_t, a.T).T


class _Stream:
    """The streaming state of a batch: rings, LSTM state, work buffers and their views."""


# One LSTM layer's views of its [o, i, f, g | c] buffer (B, 5H): all four gates, o, the three logistic
# ones, [i, f], [g, c], g, and the cell state c
_Gates = namedtuple("_Gates", ["all4", "o", "ofi", "i_f", "g_c", "g", "c"])

# One residual block's streaming step: its weights, buffers and views. A named tuple, so the step
# unpacks it positionally (as fast as a plain tuple) while everything else reads it by name.
_Block = namedtuple("_Block", [
    "w",        # the taps multiplied now: (ch, 4ch) both taps, or (ch, 2ch) the current one (deferred)
    "p", "p_now",   # that product's buffer, and its current-tap half
    "z", "za", "zb",   # the block's gate pre-activations (B, 2ch) in the shared accumulator, and halves
    "g",        # the gate output (B, ch), a slice of the skip input
    "res_w",    # residual weights (ch, ch), None for the last block
    "d",        # dilation
    "defer",    # deferred past tap: (last d inputs (d B, ch), w_past, product, by frame, ring slots) or None
    "past",     # non-deferred: the ring slot views the past-tap half is copied into, else None
    "next_in", "n_next",   # the next block's input buffers and their count
])


class TCLSTM:
    """Numpy TC-LSTM from a weights dict (torch state_dict names) and its config dict."""

    def __init__(self, tensors, cfg):
        """tensors/cfg as weights.validate accepts them (res_kernel 2: one past tap per block)."""
        self.cfg = cfg
        self._t_cache = {}          # transposed weights for batches (_transposed)
        t = tensors
        ch = cfg["channels"]
        self.ch = ch
        nb = len(cfg["dilations"])
        self.nb = nb
        self.dilations = [int(d) for d in cfg["dilations"]]
        # gated units tanh(a) * sigmoid(b): b's rows halved so one tanh serves both halves
        half_b = np.concatenate([np.ones(ch), np.full(ch, 0.5)]).astype(np.float32)
        self.in1 = _Conv(t["in1.weight"], t["in1.bias"], 1)
        self.in2 = _Conv(t["in2.weight"], t["in2.bias"], 1)
        # dilated convs without their bias: z = dil(h) + cond(c) is all that reads them, so the bias
        # rides in the control terms
        self.dil = [_Conv(t[f"blocks.{b}.dil.weight"], np.zeros_like(t[f"blocks.{b}.dil.bias"]), d, half_b)
                    for b, d in enumerate(self.dilations)]
        # 1x1 control convs of all blocks side by side: cond (K) -> (nb * 2ch)
        self.cond_w = np.ascontiguousarray(np.concatenate(
            [t[f"blocks.{b}.cond.weight"][:, :, 0].T * half_b for b in range(nb)], axis=1), dtype=np.float32)
        self.cond_b = np.concatenate([(t[f"blocks.{b}.cond.bias"] + t[f"blocks.{b}.dil.bias"]) * half_b
                                      for b in range(nb)]).astype(np.float32)
        # the gate below is 2 * tanh(a) * sigmoid(b): residual and skip weights take the 1/2
        self.res_w = [np.ascontiguousarray(0.5 * t[f"blocks.{b}.res.weight"][:, :, 0].T, dtype=np.float32)
                      for b in range(nb)]
        self.res_b = [np.asarray(t[f"blocks.{b}.res.bias"], np.float32) for b in range(nb)]
        # streaming folds the residual biases: block b reads h' + C_b, C_b the sum of the biases
        # before it, so C_b @ (both taps) joins its control terms, and its zero history (frames
        # t < d, where the past tap reads nothing) starts at -C_b @ past tap
        cum = np.cumsum([np.zeros(ch, np.float64)] + [r.astype(np.float64) for r in self.res_b[:-1]], axis=0)
        fold, self.past_init = [], []
        for b, conv in enumerate(self.dil):
            w = conv.wall.astype(np.float64)
            fold.append(cum[b] @ (w[:, :2 * ch] + w[:, 2 * ch:]))
            self.past_init.append((-cum[b] @ w[:, 2 * ch:]).astype(np.float32))
        self.cond_b_stream = (self.cond_b + np.concatenate(fold)).astype(np.float32)
        # streaming splits the taps of the blocks whose past-tap products are deferred (see the
        # module docstring): d >= 2 and a divisor of the shared ring's length
        S = max(self.dilations)
        self.w_now, self.w_past = [], []
        for conv, d in zip(self.dil, self.dilations):
            split = d >= 2 and S % d == 0
            self.w_now.append(np.ascontiguousarray(conv.wall[:, :2 * ch]) if split else None)
            self.w_past.append(np.ascontiguousarray(conv.wall[:, 2 * ch:]) if split else None)
        # skip outputs are only summed: one matmul over the concatenated gates and a constant 1
        skip_w = np.concatenate([0.5 * t[f"blocks.{b}.skip.weight"][:, :, 0].T for b in range(nb)], axis=0)
        self.skip_b = np.sum([t[f"blocks.{b}.skip.bias"] for b in range(nb)], axis=0).astype(np.float32)
        self.skip_w = np.ascontiguousarray(np.concatenate([skip_w, self.skip_b[None]]), dtype=np.float32)
        H = cfg["lstm_hidden"]
        self.H = H
        self.code = t["lstm.weight_ih_l0"].shape[1]
        L = cfg["lstm_layers"]
        # LSTM: one buffer z = [1, m, 1, h_0, 1, h_1, ...]; layer 0 reads [1, m, 1, h_0], layer l
        # [h_(l-1), 1, h_l], the head [1, h_last], each bias the row under a 1. Gates reordered
        # o, i, f, g, the logistic ones halved (one tanh, then one +1 over 3H); the step keeps c
        # right after g, so [i, f] * [g, c] is one multiply. Each h is kept doubled
        # (2h = (1 + tanh) tanh(c)), so whatever reads h takes a 1/2.
        order = np.concatenate([np.arange(3 * H, 4 * H), np.arange(0, 2 * H), np.arange(2 * H, 3 * H)])
        half_g = np.concatenate([np.full(3 * H, 0.5), np.ones(H)])
        self.h_at = [1 + self.code + l * (H + 1) + 1 for l in range(L)]   # where h_l starts in z
        self.lstm = []
        for layer in range(L):
            wih = t[f"lstm.weight_ih_l{layer}"].T * (0.5 if layer > 0 else 1.0)
            whh = 0.5 * t[f"lstm.weight_hh_l{layer}"].T
            b = (t[f"lstm.bias_ih_l{layer}"] + t[f"lstm.bias_hh_l{layer}"])[None]
            if layer == 0:
                rows = [b, wih, np.zeros_like(b), whh]
            else:
                rows = [wih, b, whh]
            w = np.concatenate(rows, axis=0)[:, order] * half_g
            self.lstm.append(np.ascontiguousarray(w, dtype=np.float32))
        self.head_w = np.ascontiguousarray(np.concatenate([t["head.bias"][None], 0.5 * t["head.weight"].T]),
                                           dtype=np.float32)
        self.D = t["in1.weight"].shape[1]
        self.Dc = self.D - 2
        self.cond_dim = t["blocks.0.cond.weight"].shape[1]
        self.ls_min = np.float32(cfg["log_sigma_min"])
        self.ls_max = np.float32(cfg["log_sigma_max"])

    def products(self):
        """[(weights, d)]: the streaming step's matrix products, each of d input rows every d frames
        (d > 1 for the deferred past taps); benchmarks/inference.py times them alone, the bandwidth floor."""
        dil = []
        for conv, w_now, w_past, d in zip(self.dil, self.w_now, self.w_past, self.dilations):
            dil += [(conv.wall, 1)] if w_past is None else [(w_now, 1), (w_past, d)]
        return [(self.in1.wall, 1), (self.in2.wall, 1)] + dil + [(w, 1) for w in self.res_w[:-1]] + \
            [(self.skip_w, 1)] + [(w, 1) for w in self.lstm] + [(self.head_w, 1)]

    # ---- conditioning: known in advance for the whole dance, so computed in one batch ----
    def cond_terms(self, cond):
        """cond (..., K) -> (..., nb * 2ch): the 1x1 control convs of every block side by side, as
        step() takes them (with the folded residual biases)."""
        return cond @ self.cond_w + self.cond_b_stream

    def cond_rows(self, rows):
        """The control-conv weights of input rows `rows` (a slice), for terms added per frame."""
        return self.cond_w[rows]

    def _head(self, zh, ls_min=None, ls_max=None):
        """zh = [1, 2 * the last LSTM output] (..., 1 + H) -> mu, log_sigma, contact logits (views of
        one new array). ls_min/ls_max: log sigma's bounds as arrays of its shape (the step's: no
        scalar operands) or None for the config's scalars."""
        out = _dot(zh, self.head_w)
        Dc = self.Dc
        ls = out[..., Dc:2 * Dc]
        _max(ls, self.ls_min if ls_min is None else ls_min, out=ls)
        _min(ls, self.ls_max if ls_max is None else ls_max, out=ls)
        return out[..., :Dc], ls, out[..., 2 * Dc:]

    def _lstm_layers(self, s):
        """One frame through the LSTM stack; s.z[:, 1:1 + code] holds its input. h_l and c_l are
        updated in place."""
        ones_3h, halves_h, product = s.ones_3h, s.halves_h, s.gate_product
        for w, x, (g4, go, g3, gif, ggc, gg, c), h in zip(s.lstm_w, s.lstm_in, s.gv, s.hv):
            product(x, w, g4)
            _tanh(g4, g4)
            _add(g3, ones_3h, g3)
            # c' = sigmoid(i) tanh(g) + sigmoid(f) c = ((1 + ti) tg + (1 + tf) c) / 2
            _mul(gif, ggc, ggc)
            _add(gg, c, c)
            _mul(c, halves_h, c)
            _tanh(c, h)
            _mul(h, go, h)

    # ---- full-sequence evaluation (reference for the streaming path and for teacher forcing) ----
    def forward_sequence(self, x, cond):
        """x (B, T, D) with frame t-1 at step t, cond (B, T, K) -> mu, log_sigma, contact logits.
        The encoder as the torch model computes it (biases where they are); the LSTM as streaming."""
        x = x.astype(np.float32)
        B, T = x.shape[:2]
        h = np.maximum(self.in1.full(x), 0)
        h = np.maximum(self.in2.full(h), 0)
        ct = cond.astype(np.float32) @ self.cond_w + self.cond_b
        ch2 = 2 * self.ch
        gates = np.zeros((B, T, self.nb * self.ch), np.float32)
        for b in range(self.nb):
            z = self.dil[b].full(h) + ct[..., b * ch2:(b + 1) * ch2]
            np.tanh(z, out=z)
            gates[..., b * self.ch:(b + 1) * self.ch] = z[..., :self.ch] * (z[..., self.ch:] + 1.0)
            h = h + gates[..., b * self.ch:(b + 1) * self.ch] @ self.res_w[b] + self.res_b[b]
        m = np.maximum(gates @ self.skip_w[:-1] + self.skip_b, 0)
        s = self.init_state(B)
        zh = np.zeros((B, T, 1 + self.H), np.float32)
        for t in range(T):
            s.m[...] = m[:, t]
            self._lstm_layers(s)
            zh[:, t] = s.head_in
        return self._head(zh)

    # ---- streaming ----
    def init_state(self, B):
        """A new batch of B takes at frame 0 (zero history)."""
        s = _Stream()
        s.t = 0
        ch, H, nb = self.ch, self.H, self.nb
        s.in_rings = [self.in1.new_ring(B), self.in2.new_ring(B)]
        s.h1 = np.zeros((B, self.in1.out), np.float32)
        S = max(self.dilations)
        s.R = np.zeros((S, B, nb * 2 * ch), np.float32)       # past-tap terms by the frame that reads them
        for b, d in enumerate(self.dilations):
            s.R[:d, :, b * 2 * ch:(b + 1) * 2 * ch] = self.past_init[b]
        s.acc = np.zeros((B, nb * 2 * ch), np.float32)
        s.p = np.zeros((B, 4 * ch), np.float32)
        s.r = np.zeros((B, ch), np.float32)
        s.gates = np.ones((B, nb * ch + 1), np.float32)       # the last column stays 1 (skip bias)
        s.p_now, s.p_past = s.p[:, :2 * ch], s.p[:, 2 * ch:]
        s.p_now_only = np.zeros((B, 2 * ch), np.float32)
        # the residual stream: block b reads its own input buffer, one of n_in (a deferred block keeps
        # its last d inputs, frame t in slot t % d), and writes block b+1's as input + residual
        ins = [np.zeros((d if self.w_past[b] is not None else 1, B, ch), np.float32)
               for b, d in enumerate(self.dilations)]
        s.blocks = []
        for b, d in enumerate(self.dilations):
            cols = slice(b * 2 * ch, (b + 1) * 2 * ch)
            zb = s.acc[:, cols]
            res_w = self.res_w[b] if b < nb - 1 else None
            nxt = (list(ins[b + 1]), len(ins[b + 1])) if b < nb - 1 else (None, 1)   # block b+1's input buffers
            common = dict(z=zb, za=zb[:, :ch], zb=zb[:, ch:], g=s.gates[:, b * ch:(b + 1) * ch], res_w=res_w, d=d,
                          next_in=nxt[0], n_next=nxt[1])
            if self.w_past[b] is None:   # both taps in one product, the past one into its slot
                past = [s.R[k][:, cols] for k in range(S)]
                s.blocks.append(_Block(w=self.dil[b].wall, p=s.p, p_now=s.p_now, defer=None, past=past, **common))
            else:                        # the last d inputs, by the past tap every d frames
                prod = np.zeros((d * B, 2 * ch), np.float32)
                # the slots of frames t+1 .. t+d, for t + 1 a multiple of d (d divides S: no wrap)
                dest = [s.R[a:a + d, :, cols] for a in range(0, S, d)]
                defer = (ins[b].reshape(d * B, ch), self.w_past[b], prod, prod.reshape(d, B, 2 * ch), dest)
                s.blocks.append(_Block(w=self.w_now[b], p=s.p_now_only, p_now=s.p_now_only, defer=defer, past=None,
                                       **common))
        s.first_in = (list(ins[0]), len(ins[0]))
        L = len(self.lstm)
        s.z = np.zeros((B, self.h_at[-1] + H), np.float32)
        s.z[:, 0] = 1.0
        for a in self.h_at:
            s.z[:, a - 1] = 1.0
        s.m = s.z[:, 1:1 + self.code]
        s.lstm_in = [s.z[:, :self.h_at[0] + H]] + [s.z[:, self.h_at[l - 1]:self.h_at[l] + H] for l in range(1, L)]
        s.hv = [s.z[:, a:a + H] for a in self.h_at]
        s.head_in = s.z[:, self.h_at[-1] - 1:]
        # per layer [o, i, f, g | c]: the gates, then the cell state
        s.gc = [np.zeros((B, 5 * H), np.float32) for _ in range(L)]
        s.gv = [_Gates(all4=g[:, :4 * H], o=g[:, :H], ofi=g[:, :3 * H], i_f=g[:, H:3 * H], g_c=g[:, 3 * H:],
                       g=g[:, 3 * H:4 * H], c=g[:, 4 * H:]) for g in s.gc]
        # constants of the step's elementwise operations (see the module docstring)
        s.zeros_h1, s.zeros_ch, s.zeros_m = np.zeros_like(s.h1), np.zeros((B, ch), np.float32), np.zeros_like(s.m)
        s.ones_ch = np.ones((B, ch), np.float32)
        s.ones_3h = np.ones((B, 3 * H), np.float32)
        s.halves_h = np.full((B, H), 0.5, np.float32)
        s.ls_min, s.ls_max = (np.full((B, self.Dc), v, np.float32) for v in (self.ls_min, self.ls_max))
        # m and the gates are slices of rows: contiguous for one take only, which np.dot's out requires
        if s.m.flags.c_contiguous:
            s.skip_product, s.skip_w = np.dot, self.skip_w
        else:
            s.skip_product, s.skip_w = _dot_t, self._transposed("skip_w")
        if s.gv[0].all4.flags.c_contiguous:
            s.gate_product, s.lstm_w = np.dot, self.lstm
        else:
            s.gate_product, s.lstm_w = _dot_t, self._transposed("lstm")
        # what carries a take from frame to frame, with its batch axis (copy_take)
        s.carried = ([(ring, 1) for ring, _ in s.in_rings] + [(ins_b, 1) for ins_b in ins]
                     + [(blk.defer[3], 1) for blk in s.blocks if blk.defer is not None]
                     + [(s.R, 1), (s.h1, 0), (s.acc, 0), (s.p, 0), (s.r, 0), (s.gates, 0), (s.p_now_only, 0),
                        (s.z, 0)] + [(g, 0) for g in s.gc])
        return s

    def _transposed(self, name):
        """The weights `name` (an array or a list of them) transposed, made on first use: only a
        batch of takes multiplies by them (_dot_t)."""
        if name not in self._t_cache:
            w = getattr(self, name)
            t = lambda a: np.ascontiguousarray(a.T)   # noqa: E731
            self._t_cache[name] = [t(a) for a in w] if isinstance(w, list) else t(w)
        return self._t_cache[name]

    @staticmethod
    def copy_take(s, src):
        """Every take of the batch state s goes on from where take src is (its rings, LSTM state and
        buffers copied into the other rows): candidates of one take branching again from the chosen
        one (core.beatpick)."""
        for a, axis in s.carried:
            if axis == 0:
                a[:] = a[src]
            else:
                a[:, :] = a[:, src:src + 1]

    def step(self, s, x, cond_t):
        """One frame for every take. x (B, D) the previous frame, cond_t (B or 1, nb * 2ch) this frame's
        control terms (from cond_terms). Returns mu (B, Dc), log_sigma (B, Dc), contact logits (B, 2),
        new arrays."""
        t = s.t
        if x.dtype != np.float32:
            x = x.astype(np.float32)
        h1 = s.h1
        self.in1.step(s.in_rings[0], t, x, h1)
        _max(h1, s.zeros_h1, out=h1)
        S = s.R.shape[0]
        _add(s.R[t % S], cond_t, s.acc)
        r, ones_ch = s.r, s.ones_ch
        # each block's input is its own buffer (a deferred block's: the slot of frame t among its
        # last d), which the block before writes as input + residual: no copy of the stream
        inputs, n_in = s.first_in
        h = inputs[t % n_in]
        self.in2.step(s.in_rings[1], t, h1, h)
        _max(h, s.zeros_ch, out=h)
        for w, p, p_now, z, za, zb, g, res_w, d, defer, past, next_in, n_next in s.blocks:
            _dot(h, w, p)
            _add(z, p_now, z)
            if defer is None:
                past[(t + d) % S][...] = s.p_past      # (item assignment: half of np.copyto's cost)
            elif t % d == d - 1:
                ins_rows, w_past, prod, prod_frames, dest = defer
                _dot(ins_rows, w_past, prod)
                dest[(t + 1) % S // d][...] = prod_frames
            _tanh(z, z)
            _add(zb, ones_ch, zb)
            _mul(za, zb, g)
            if res_w is not None:  # the last residual output feeds nothing
                _dot(g, res_w, r)
                nxt = next_in[t % n_next]
                _add(h, r, nxt)
                h = nxt
        s.skip_product(s.gates, s.skip_w, s.m)
        _max(s.m, s.zeros_m, out=s.m)
        self._lstm_layers(s)
        s.t = t + 1
        return self._head(s.head_in, s.ls_min, s.ls_max)
