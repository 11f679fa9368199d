"""TC-LSTM inference in numpy, streaming: each new frame costs O(1) in the sequence length.

Every causal convolution keeps a ring buffer of only the inputs its taps read ((k-1)*d + 1
frames); the LSTM keeps (h, c). Several takes run together as a batch (B). The torch twin is
training/model.py; tests/test_parity.py checks both agree, and that streaming equals the
full-sequence evaluation here (`forward_sequence`).
"""
import numpy as np


def _sigmoid(x):
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # overflow-free logistic


class _Conv:
    """Causal conv: torch weight (out, in, k) -> taps (k, in, out); tap i reads x[t - (k-1-i)*d]."""

    def __init__(self, w, b, dilation):
        self.taps = np.ascontiguousarray(np.transpose(w, (2, 1, 0)), dtype=np.float32)
        self.b = b.astype(np.float32)
        self.k = w.shape[2]
        self.d = dilation
        self.span = (self.k - 1) * dilation + 1
        # the taps that read the past, stacked for one matmul over a gathered buffer
        self.past = np.ascontiguousarray(self.taps[:-1].reshape(-1, self.taps.shape[2])) if self.k > 1 else None
        self.past_offsets = [(self.k - 1 - i) * dilation for i in range(self.k - 1)]  # frames back per past tap

    def full(self, x):
        """x (B, T, in) -> (B, T, out), zero history before t = 0."""
        B, T, _ = x.shape
        pad = np.concatenate([np.zeros((B, self.span - 1, x.shape[2]), x.dtype), x], axis=1)
        out = np.broadcast_to(self.b, (B, T, self.b.shape[0])).copy()
        for i in range(self.k):
            s = i * self.d
            out += pad[:, s:s + T] @ self.taps[i]
        return out


class _Ring:
    """Last `span` inputs of one conv per take; `read(offsets)` gathers x[t - o] for each o."""

    def __init__(self, B, span, ch):
        self.buf = np.zeros((B, span, ch), np.float32)
        self.span = span
        self.pos = 0  # slot that holds frame t after push

    def push(self, x):
        self.pos = (self.pos + 1) % self.span
        self.buf[:, self.pos] = x

    def gather(self, offsets):
        idx = [(self.pos - o) % self.span for o in offsets]
        return self.buf[:, idx].reshape(self.buf.shape[0], -1)


class TCLSTM:
    """Numpy TC-LSTM from a weights dict (torch state_dict names) and its config dict."""

    def __init__(self, tensors, cfg):
        self.cfg = cfg
        t = tensors
        self.in1 = _Conv(t["in1.weight"], t["in1.bias"], 1)
        self.in2 = _Conv(t["in2.weight"], t["in2.bias"], 1)
        self.blocks = []
        for b, d in enumerate(cfg["dilations"]):
            p = f"blocks.{b}."
            self.blocks.append({
                "dil": _Conv(t[p + "dil.weight"], t[p + "dil.bias"], d),
                "cond_w": np.ascontiguousarray(t[p + "cond.weight"][:, :, 0].T), "cond_b": t[p + "cond.bias"],
            })
        ch = cfg["channels"]
        # residual and skip 1x1 convs of all blocks
        self.res_w = [np.ascontiguousarray(t[f"blocks.{b}.res.weight"][:, :, 0].T) for b in range(len(self.blocks))]
        self.res_b = [t[f"blocks.{b}.res.bias"] for b in range(len(self.blocks))]
        # skip outputs are only summed: one matmul over the concatenated gates
        self.skip_w = np.ascontiguousarray(np.concatenate(
            [t[f"blocks.{b}.skip.weight"][:, :, 0].T for b in range(len(self.blocks))], axis=0))
        self.skip_b = np.sum([t[f"blocks.{b}.skip.bias"] for b in range(len(self.blocks))], axis=0)
        self.lstm = []
        for layer in range(cfg["lstm_layers"]):
            self.lstm.append((np.ascontiguousarray(t[f"lstm.weight_ih_l{layer}"].T),
                              np.ascontiguousarray(t[f"lstm.weight_hh_l{layer}"].T),
                              (t[f"lstm.bias_ih_l{layer}"] + t[f"lstm.bias_hh_l{layer}"]).astype(np.float32)))
        self.head_w = np.ascontiguousarray(t["head.weight"].T)
        self.head_b = t["head.bias"]
        self.H = cfg["lstm_hidden"]
        self.ch = ch
        self.D = t["in1.weight"].shape[1]
        self.Dc = self.D - 2
        self.cond_dim = t["blocks.0.cond.weight"].shape[1]

    # ---- conditioning: known in advance for the whole dance, so computed in one batch ----
    def cond_terms(self, cond):
        """cond (B, T, K) -> per block (B, T, 2ch) contributions of the 1x1 control convs."""
        return [cond @ blk["cond_w"] + blk["cond_b"] for blk in self.blocks]

    def _head(self, y):
        out = y @ self.head_w + self.head_b
        Dc = self.Dc
        ls = np.clip(out[..., Dc:2 * Dc], self.cfg["log_sigma_min"], self.cfg["log_sigma_max"])
        return out[..., :Dc], ls, out[..., 2 * Dc:]

    def _lstm_step(self, x, state, layer):
        wih, whh, b = self.lstm[layer]
        h, c = state[layer]
        H = self.H
        g = x @ wih + h @ whh + b
        i = _sigmoid(g[:, :H])
        f = _sigmoid(g[:, H:2 * H])
        gg = np.tanh(g[:, 2 * H:3 * H])
        o = _sigmoid(g[:, 3 * H:])
        c = f * c + i * gg
        h = o * np.tanh(c)
        state[layer] = (h, c)
        return h

    # ---- full-sequence evaluation (reference for the streaming path and for teacher forcing) ----
    def forward_sequence(self, x, cond):
        """x (B, T, D) with frame t-1 at step t, cond (B, T, K) -> mu, log_sigma, contact logits."""
        x = x.astype(np.float32)
        h = np.maximum(self.in1.full(x), 0)
        h = np.maximum(self.in2.full(h), 0)
        cts = self.cond_terms(cond.astype(np.float32))
        gates = []
        ch = self.ch
        for blk, ct, rw, rb in zip(self.blocks, cts, self.res_w, self.res_b):
            z = blk["dil"].full(h) + ct
            g = np.tanh(z[..., :ch]) * _sigmoid(z[..., ch:])
            gates.append(g)
            h = h + g @ rw + rb
        m = np.maximum(np.concatenate(gates, axis=-1) @ self.skip_w + self.skip_b, 0)
        B, T = x.shape[:2]
        state = [(np.zeros((B, self.H), np.float32), np.zeros((B, self.H), np.float32)) for _ in self.lstm]
        ys = np.zeros((B, T, self.H), np.float32)
        for t in range(T):
            y = m[:, t]
            for layer in range(len(self.lstm)):
                y = self._lstm_step(y, state, layer)
            ys[:, t] = y
        return self._head(ys)

    # ---- streaming ----
    def init_state(self, B):
        convs = [self.in1, self.in2] + [blk["dil"] for blk in self.blocks]
        rings = [_Ring(B, c.span, c.taps.shape[1]) for c in convs]
        lstm = [(np.zeros((B, self.H), np.float32), np.zeros((B, self.H), np.float32)) for _ in self.lstm]
        return {"rings": rings, "lstm": lstm}

    @staticmethod
    def _conv_step(conv, ring, x):
        ring.push(x)
        out = x @ conv.taps[-1] + conv.b
        if conv.past is not None:
            out += ring.gather(conv.past_offsets) @ conv.past
        return out

    def step(self, state, x, cond_t):
        """One frame for every take. x (B, D) the previous frame, cond_t list of (B, 2ch) per block
        (from cond_terms). Returns mu (B, Dc), log_sigma (B, Dc), contact logits (B, 2)."""
        rings = state["rings"]
        x = x.astype(np.float32)
        h = np.maximum(self._conv_step(self.in1, rings[0], x), 0)
        h = np.maximum(self._conv_step(self.in2, rings[1], h), 0)
        ch = self.ch
        gates = []
        for b, blk in enumerate(self.blocks):
            z = self._conv_step(blk["dil"], rings[2 + b], h) + cond_t[b]
            g = np.tanh(z[:, :ch]) * _sigmoid(z[:, ch:])
            gates.append(g)
            if b + 1 < len(self.blocks):  # the last residual output feeds nothing
                h = h + g @ self.res_w[b] + self.res_b[b]
        y = np.maximum(np.concatenate(gates, axis=-1) @ self.skip_w + self.skip_b, 0)
        for layer in range(len(self.lstm)):
            y = self._lstm_step(y, state["lstm"], layer)
        return self._head(y)
