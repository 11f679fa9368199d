"""The weights file: round trip, clear WeightsError for wrong files, fuzzing of loads."""
import json

import numpy as np
import pytest

from conftest import tiny_weights
from dance_synth_addon.core import weights as W
from dance_synth_addon.core.errors import WeightsError


def test_round_trip(tiny_weights_path):
    t, meta = W.load(tiny_weights_path)
    assert meta["format_version"] == W.FORMAT_VERSION
    assert t["in1.weight"].dtype == np.float32 and "seeds" in t


def rewrite(src, dst, edit_meta=None, edit_tensors=None):
    with np.load(src, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        tensors = {k: z[k] for k in z.files if k != "meta"}
    if edit_meta:
        edit_meta(meta)
    if edit_tensors:
        edit_tensors(tensors)
    np.savez(dst, meta=np.array(json.dumps(meta)), **tensors)
    return dst


@pytest.mark.parametrize("edit_meta,edit_tensors,msg", [
    (lambda m: m.update(format_version=99), None, "format version 99"),
    (lambda m: m.pop("styles"), None, "meta lacks 'styles'"),
    (None, lambda t: t.pop("head.bias"), "missing tensor 'head.bias'"),
    (None, lambda t: t.update({"in1.weight": t["in1.weight"][:, :, :2]}), "in1.weight' has shape"),
    (None, lambda t: t["head.weight"].__setitem__((0, 0), np.nan), "non-finite"),
    (lambda m: m.update(norm_std=[0.0] * len(m["norm_std"])), None, "norm_std must be positive"),
    (lambda m: m["melody_stats"]["waltz"].update(quantiles=[1.0, 2.0]), None, "melody quantiles of 'waltz'"),
    (lambda m: m["melody_stats"]["waltz"].update(quantiles=list(np.linspace(5, 1, 21))), None, "non-decreasing"),
    (lambda m: m["melody_stats"]["waltz"].update(quantiles=[float("nan")] * 21), None, "finite"),
    (lambda m: m["melody_stats"]["waltz"].update(quantiles="fast"), None, "malformed meta"),
    (lambda m: m.update(control_channels=["trend_1", "beat_sin"]), None, "control channels .* not the ones"),
    (lambda m: m["config"].update(beat_phase="yes"), None, "beat_phase must be true or false"),
    (lambda m: m["config"].update(beat_phase=True), None, "cond.weight' has shape"),
    (lambda m: m.update(sampling={"step_interval": {"waltz": 0.0}}), None, "step_interval must map styles"),
    (lambda m: m.update(sampling={"step_interval": {"jive": 0.5}}), None, "step_interval must map styles"),
    (lambda m: m["config"].update(res_kernel=3), lambda t: [t.update({k: np.concatenate([v, v[:, :, :1]], 2)})
                                                            for k, v in list(t.items()) if k.endswith("dil.weight")],
     "res_kernel must be .* got 3"),
])
def test_wrong_files_raise_clear_errors(tmp_path, tiny_weights_path, edit_meta, edit_tensors, msg):
    p = rewrite(tiny_weights_path, str(tmp_path / "bad.npz"), edit_meta, edit_tensors)
    with pytest.raises(WeightsError, match=msg):
        W.load(p)


def test_foreign_and_pickled_files(tmp_path):
    p = tmp_path / "x.npz"
    p.write_bytes(b"not a zip at all")
    with pytest.raises(WeightsError, match="unreadable"):
        W.load(str(p))
    np.savez(str(p), a=np.zeros(3))
    with pytest.raises(WeightsError, match="no 'meta'"):
        W.load(str(p))
    np.savez(str(p), meta=np.array("{}"), obj=np.array([{"a": 1}], dtype=object))
    with pytest.raises(WeightsError):
        W.load(str(p))
    with pytest.raises(WeightsError, match="no weights file"):
        W.load(str(tmp_path / "missing.npz"))


def test_fuzz_weights(tmp_path):
    """1,000 truncated or byte-flipped weights files: only WeightsError, never anything else."""
    src = tiny_weights(str(tmp_path / "t.npz"), seed=1)
    with np.load(src, allow_pickle=False) as z:  # an uncompressed copy so byte flips hit arrays
        np.savez(str(tmp_path / "u.npz"), **{k: z[k] for k in z.files})
    raw = (tmp_path / "u.npz").read_bytes()
    rng = np.random.default_rng(5)
    p = tmp_path / "f.npz"
    loaded = 0
    for i in range(1000):
        b = bytearray(raw)
        if i % 2:
            b = b[: rng.integers(len(b))]
        else:
            for _ in range(rng.integers(1, 20)):
                b[rng.integers(len(b))] = rng.integers(256)
        p.write_bytes(bytes(b))
        try:
            W.load(str(p))
            loaded += 1
        except WeightsError:
            pass
    assert loaded < 1000
