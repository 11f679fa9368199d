"""Audio decoding for the melody line: WAV (PCM 8/16/24/32-bit, float 32/64) with the stdlib,
other formats (mp3, ogg, flac, ...) through Blender's `aud` module when it is importable
(inside Blender, or beside the bpy wheel). Returns mono float32 samples and the sample rate.
"""
import importlib
import os
import struct

import numpy as np

from .errors import AudioError

MAX_SECONDS = 3 * 3600  # refuse absurd files instead of allocating for them


def load(path):
    """path -> (mono float32 samples (n,), sample rate in Hz)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise AudioError(f"{path}: no such audio file")
    with open(path, "rb") as f:
        head = f.read(12)
    if head[:4] == b"RIFF" and head[8:12] == b"WAVE":
        return read_wav(path)
    return _load_with_aud(path)


def _load_with_aud(path):
    try:
        aud = importlib.import_module("aud")  # optional platform decoder, not a dependency
    except ImportError:
        raise AudioError(f"{path}: not a WAV file; mp3/ogg/flac are decoded by Blender's 'aud' module, "
                         "which is not available here (run inside Blender or install the bpy wheel)") from None
    try:
        snd = aud.Sound(path)
        rate, channels = snd.specs
        data = np.asarray(snd.data(), dtype=np.float32)
    except Exception as e:  # aud raises its own AUDError; any failure here means undecodable
        raise AudioError(f"{path}: cannot decode audio ({e})") from None
    if data.ndim != 2 or data.shape[0] == 0 or rate <= 0:
        raise AudioError(f"{path}: audio has no samples")
    return data.mean(axis=1).astype(np.float32), float(rate)


def read_wav(path):
    with open(path, "rb") as f:
        raw = f.read()
    return parse_wav(raw, path)


def parse_wav(raw, name="<wav>"):
    if len(raw) < 12 or raw[:4] != b"RIFF" or raw[8:12] != b"WAVE":
        raise AudioError(f"{name}: not a RIFF/WAVE file")
    pos, fmt, data = 12, None, None
    while pos + 8 <= len(raw):
        cid = raw[pos:pos + 4]
        size = struct.unpack("<I", raw[pos + 4:pos + 8])[0]
        body = raw[pos + 8:pos + 8 + size]
        if cid == b"fmt ":
            if len(body) < 16:
                raise AudioError(f"{name}: truncated fmt chunk")
            tag, ch, rate, _, align, bits = struct.unpack("<HHIIHH", body[:16])
            if tag == 0xFFFE and len(body) >= 26:  # WAVE_FORMAT_EXTENSIBLE: real tag in the GUID
                tag = struct.unpack("<H", body[24:26])[0]
            fmt = (tag, ch, rate, align, bits)
        elif cid == b"data":
            data = body  # may be shorter than declared in a truncated file: use what is there
            break
        pos += 8 + size + (size & 1)
    if fmt is None:
        raise AudioError(f"{name}: WAV has no fmt chunk")
    if data is None:
        raise AudioError(f"{name}: WAV has no data chunk")
    tag, ch, rate, align, bits = fmt
    if ch < 1 or ch > 64 or rate < 1000 or rate > 768000:
        raise AudioError(f"{name}: unsupported WAV ({ch} channels, {rate} Hz)")
    kinds = {(1, 8): "u1", (1, 16): "<i2", (1, 24): "i24", (1, 32): "<i4", (3, 32): "<f4", (3, 64): "<f8"}
    kind = kinds.get((tag, bits))
    if kind is None:
        raise AudioError(f"{name}: unsupported WAV encoding (format {tag}, {bits} bits); use PCM or float")
    width = bits // 8
    n = len(data) // (width * ch)
    if n == 0:
        raise AudioError(f"{name}: WAV has no samples")
    if n / rate > MAX_SECONDS:
        raise AudioError(f"{name}: longer than {MAX_SECONDS // 3600} hours")
    buf = data[: n * width * ch]
    if kind == "u1":
        x = (np.frombuffer(buf, np.uint8).astype(np.float32) - 128.0) / 128.0
    elif kind == "i24":
        b = np.frombuffer(buf, np.uint8).reshape(-1, 3).astype(np.int32)
        v = b[:, 0] | (b[:, 1] << 8) | (b[:, 2] << 16)
        v = np.where(v >= 1 << 23, v - (1 << 24), v)
        x = v.astype(np.float32) / float(1 << 23)
    elif kind.startswith("<i"):
        x = np.frombuffer(buf, kind).astype(np.float32) / float(2 ** (bits - 1))
    else:
        x = np.frombuffer(buf, kind).astype(np.float32)
    x = x.reshape(n, ch).mean(axis=1)
    if not np.all(np.isfinite(x)):
        raise AudioError(f"{name}: WAV contains non-finite samples")
    return x.astype(np.float32), float(rate)


def write_wav(path, samples, rate):
    """Write mono or (n, ch) float samples in [-1, 1] as 16-bit PCM (used for the example song)."""
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    pcm = (np.clip(x, -1.0, 1.0) * 32767.0).round().astype("<i2")
    ch = pcm.shape[1]
    data = pcm.tobytes()
    header = b"RIFF" + struct.pack("<I", 36 + len(data)) + b"WAVE"
    header += b"fmt " + struct.pack("<IHHIIHH", 16, 1, ch, int(rate), int(rate) * 2 * ch, 2 * ch, 16)
    header += b"data" + struct.pack("<I", len(data))
    with open(path, "wb") as f:
        f.write(header + data)
