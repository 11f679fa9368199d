"""TC-LSTM inference in numpy, streaming: each new frame costs O(1) in the sequence length.

Every causal convolution multiplies its new input by all its taps at once and keeps a ring of
the partial sums that later frames will need ((k-1)*d + 1 slots; the two-tap dilated convs keep
only x(t') @ first tap for the last d frames, their bias riding in the control terms); the LSTM
keeps (h, c).
Several takes run together as a batch (B). The torch twin is training/model.py;
tests/test_parity.py checks both agree, and that streaming equals the full-sequence evaluation
here (`forward_sequence`).

Speed (benchmarks/inference.py): a step is ~30 matrix products over 12 MB of weights, so it is
bound by memory bandwidth, and every other numpy call is overhead. Hence the weights are stored
pre-arranged, with exact power-of-two scalings: every logistic is computed as
sigmoid(x) = (1 + tanh(x / 2)) / 2, the 1/2 inside folded into the weights that make x and the
1/2 outside into the weights that read the gate, so each gated unit costs one tanh.
"""
import numpy as np


class _Conv:
    """Causal conv: torch weight (out, in, k); output(t) = b + sum_i W[:, :, i] x(t - (k-1-i) d).

    `wall` (in, k*out) holds the taps by how far ahead they act: block j of columns is the tap
    that x(t) contributes to output(t + j*d)."""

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
        """Partial sums of outputs still to come, one slot per frame in the span; start at the bias
        (zero history)."""
        return np.broadcast_to(self.b, (self.span, B, self.out)).copy()

    def new_past(self, B):
        """For k = 2 without bias (step_past): x(t - d) @ first tap, one slot per frame of the
        dilation; zero history."""
        return np.zeros((self.d, B, self.out), np.float32)

    def step_past(self, past, t, x):
        """step() for a bias-free two-tap conv: past holds x(t - d) @ W[:, :, 0] at slot t % d."""
        p = x @ self.wall
        slot = t % self.d
        y = p[:, :self.out]
        y += past[slot]
        past[slot] = p[:, self.out:]
        return y

    def step(self, ring, t, x):
        """x (B, in) at frame t -> output(t); adds x's share of the next outputs into the ring."""
        p = x @ self.wall
        o, s = self.out, self.span
        slot = t % s
        y = p[:, :o] + ring[slot]
        ring[slot] = self.b                     # this slot next holds frame t + span
        for j in range(1, self.k):
            ring[(t + j * self.d) % s] += p[:, j * o:(j + 1) * o]
        return y


class TCLSTM:
    """Numpy TC-LSTM from a weights dict (torch state_dict names) and its config dict."""

    def __init__(self, tensors, cfg):
        """tensors/cfg as weights.validate accepts them (res_kernel 2: step_past)."""
        self.cfg = cfg
        t = tensors
        ch = cfg["channels"]
        self.ch = ch
        nb = len(cfg["dilations"])
        self.nb = nb
        # gated units tanh(a) * sigmoid(b): b's rows halved so one tanh serves both halves
        half_b = np.concatenate([np.ones(ch), np.full(ch, 0.5)]).astype(np.float32)
        self.in1 = _Conv(t["in1.weight"], t["in1.bias"], 1)
        self.in2 = _Conv(t["in2.weight"], t["in2.bias"], 1)
        # dilated convs without their bias: z = dil(h) + cond(c) is all that reads them, so the bias
        # rides in the control terms (cond_b) and the conv's ring needs no reset to it
        self.dil = [_Conv(t[f"blocks.{b}.dil.weight"], np.zeros_like(t[f"blocks.{b}.dil.bias"]), d, half_b)
                    for b, d in enumerate(cfg["dilations"])]
        # 1x1 control convs of all blocks side by side: cond (K) -> (nb * 2ch)
        self.cond_w = np.ascontiguousarray(np.concatenate(
            [t[f"blocks.{b}.cond.weight"][:, :, 0].T * half_b for b in range(nb)], axis=1), dtype=np.float32)
        self.cond_b = np.concatenate([(t[f"blocks.{b}.cond.bias"] + t[f"blocks.{b}.dil.bias"]) * half_b
                                      for b in range(nb)]).astype(np.float32)
        # the gate below is 2 * tanh(a) * sigmoid(b): residual and skip weights take the 1/2
        self.res_w = [np.ascontiguousarray(0.5 * t[f"blocks.{b}.res.weight"][:, :, 0].T, dtype=np.float32)
                      for b in range(nb)]
        self.res_b = [np.asarray(t[f"blocks.{b}.res.bias"], np.float32) for b in range(nb)]
        # skip outputs are only summed: one matmul over the concatenated gates
        self.skip_w = np.ascontiguousarray(np.concatenate(
            [0.5 * t[f"blocks.{b}.skip.weight"][:, :, 0].T for b in range(nb)], axis=0), dtype=np.float32)
        self.skip_b = np.sum([t[f"blocks.{b}.skip.bias"] for b in range(nb)], axis=0).astype(np.float32)
        H = cfg["lstm_hidden"]
        self.H = H
        # LSTM gates i, f, g, o: i, f, o halved (logistic via tanh); input and recurrent weights
        # stacked for one matmul over [x, h]. Each layer's h is kept doubled (2h = (1 + tanh) tanh(c)),
        # so whatever reads h takes a 1/2.
        half_g = np.concatenate([np.full(2 * H, 0.5), np.ones(H), np.full(H, 0.5)]).astype(np.float32)
        self.lstm = []
        for layer in range(cfg["lstm_layers"]):
            wih = t[f"lstm.weight_ih_l{layer}"].T * (0.5 if layer > 0 else 1.0)
            whh = 0.5 * t[f"lstm.weight_hh_l{layer}"].T
            w = np.concatenate([wih, whh], axis=0) * half_g
            b = (t[f"lstm.bias_ih_l{layer}"] + t[f"lstm.bias_hh_l{layer}"]) * half_g
            self.lstm.append((np.ascontiguousarray(w, dtype=np.float32), b.astype(np.float32)))
        self.code = t["lstm.weight_ih_l0"].shape[1]
        self.head_w = np.ascontiguousarray(0.5 * t["head.weight"].T, dtype=np.float32)
        self.head_b = np.asarray(t["head.bias"], np.float32)
        self.D = t["in1.weight"].shape[1]
        self.Dc = self.D - 2
        self.cond_dim = t["blocks.0.cond.weight"].shape[1]
        self.ls_min = np.float32(cfg["log_sigma_min"])
        self.ls_max = np.float32(cfg["log_sigma_max"])

    # ---- conditioning: known in advance for the whole dance, so computed in one batch ----
    def cond_terms(self, cond):
        """cond (..., K) -> (..., nb * 2ch): the 1x1 control convs of every block, side by side."""
        return cond @ self.cond_w + self.cond_b

    def cond_rows(self, rows):
        """The control-conv weights of input rows `rows` (a slice), for terms added per frame."""
        return self.cond_w[rows]

    def _head(self, y2):
        """y2 = 2 * the last LSTM output."""
        out = y2 @ self.head_w + self.head_b
        Dc = self.Dc
        ls = np.minimum(np.maximum(out[..., Dc:2 * Dc], self.ls_min), self.ls_max)
        return out[..., :Dc], ls, out[..., 2 * Dc:]

    def _gate(self, z, out):
        """z (halved sigmoid half) -> out = 2 tanh(a) sigmoid(b)."""
        ch = self.ch
        np.tanh(z, out=z)
        np.multiply(z[..., :ch], z[..., ch:] + 1.0, out=out)

    def _lstm_cell(self, xh, c, layer):
        """xh (B, in + H) = [input, 2h]; c updated in place; returns 2h."""
        w, b = self.lstm[layer]
        H = self.H
        g = xh @ w
        g += b
        np.tanh(g, out=g)
        # c' = sigmoid(f) c + sigmoid(i) tanh(g) = ((1 + tf) c + (1 + ti) tg) / 2
        c *= g[:, H:2 * H] + 1.0
        ig = g[:, :H] + 1.0
        ig *= g[:, 2 * H:3 * H]
        c += ig
        c *= 0.5
        h2 = np.tanh(c)
        h2 *= g[:, 3 * H:] + 1.0
        return h2

    # ---- full-sequence evaluation (reference for the streaming path and for teacher forcing) ----
    def forward_sequence(self, x, cond):
        """x (B, T, D) with frame t-1 at step t, cond (B, T, K) -> mu, log_sigma, contact logits."""
        x = x.astype(np.float32)
        B, T = x.shape[:2]
        h = np.maximum(self.in1.full(x), 0)
        h = np.maximum(self.in2.full(h), 0)
        ct = self.cond_terms(cond.astype(np.float32))
        ch2 = 2 * self.ch
        gates = np.zeros((B, T, self.nb * self.ch), np.float32)
        for b in range(self.nb):
            z = self.dil[b].full(h) + ct[..., b * ch2:(b + 1) * ch2]
            g = gates[..., b * self.ch:(b + 1) * self.ch]
            self._gate(z, g)
            h = h + g @ self.res_w[b] + self.res_b[b]
        m = np.maximum(gates @ self.skip_w + self.skip_b, 0)
        H = self.H
        st = self.init_state(B)
        xh, cs = st["xh"], st["c"]
        ys = np.zeros((B, T, H), np.float32)
        for t in range(T):
            xh[0][:, :self.code] = m[:, t]
            ys[:, t] = self._lstm_layers(xh, cs)
        return self._head(ys)

    def _lstm_layers(self, xh, cs):
        """One frame through the LSTM stack; xh[l][:, :in] holds layer l's input. Returns 2h."""
        H = self.H
        for layer in range(len(self.lstm)):
            h2 = self._lstm_cell(xh[layer], cs[layer], layer)
            xh[layer][:, -H:] = h2                 # recurrent input of the next frame
            if layer + 1 < len(self.lstm):
                xh[layer + 1][:, :H] = h2
        return h2

    # ---- streaming ----
    def init_state(self, B):
        H = self.H
        return {"t": 0, "rings": [self.in1.new_ring(B), self.in2.new_ring(B)] + [c.new_past(B) for c in self.dil],
                "xh": [np.zeros((B, self.code + H), np.float32)] +
                      [np.zeros((B, 2 * H), np.float32) for _ in self.lstm[1:]],
                "c": [np.zeros((B, H), np.float32) for _ in self.lstm],
                "gates": np.zeros((B, self.nb * self.ch), np.float32)}

    def step(self, state, x, cond_t):
        """One frame for every take. x (B, D) the previous frame, cond_t (B or 1, nb * 2ch) this frame's
        control terms (from cond_terms). Returns mu (B, Dc), log_sigma (B, Dc), contact logits (B, 2)."""
        t = state["t"]
        rings = state["rings"]
        x = np.asarray(x, np.float32)
        h = self.in1.step(rings[0], t, x)
        np.maximum(h, 0, out=h)
        h = self.in2.step(rings[1], t, h)
        np.maximum(h, 0, out=h)
        ch, ch2 = self.ch, 2 * self.ch
        gates = state["gates"]
        last = self.nb - 1
        for b, conv in enumerate(self.dil):
            z = conv.step_past(rings[2 + b], t, h)
            z += cond_t[:, b * ch2:(b + 1) * ch2]
            g = gates[:, b * ch:(b + 1) * ch]
            self._gate(z, g)
            if b < last:  # the last residual output feeds nothing
                h = h + g @ self.res_w[b]
                h += self.res_b[b]
        xh0 = state["xh"][0]
        m = xh0[:, :self.code]
        m[...] = gates @ self.skip_w
        m += self.skip_b
        np.maximum(m, 0, out=m)
        y2 = self._lstm_layers(state["xh"], state["c"])
        state["t"] = t + 1
        return self._head(y2)
