"""Audio decoding for the melody line: WAV (PCM 8/16/24/32-bit, float 32/64) with the stdlib,
other formats (mp3, ogg, flac, ...) through Blender's `aud` module when it is importable
(inside Blender, or beside the bpy wheel). Returns mono float32 samples and the sample rate.
"""
import importlib
import io
import os
import struct

import numpy as np

from .errors import AudioError

MAX_SECONDS = 3 * 3600  # the longest song read: a file claiming more is refused before reading
CHUNK_FRAMES = 1 << 18  # WAV frames converted at a time (peak memory: the mono output + one chunk)
_MAX_CHUNKS = 10_000    # RIFF chunks scanned before giving up on finding fmt and data


def load(path, max_seconds=None):
    """path -> (mono float32 samples (n,), sample rate in Hz); only the first `max_seconds` are
    decoded when given (a 10 s dance from a 3-hour WAV reads 10 s of it)."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise AudioError(f"{path}: is a folder, not an audio file")
    if not os.path.isfile(path):
        raise AudioError(f"{path}: no such audio file")
    size = os.path.getsize(path)
    if size == 0:
        raise AudioError(f"{path}: the file is empty (0 bytes)")
    with open(path, "rb") as f:
        head = f.read(12)
    if head[:4] == b"RIFF" and head[8:12] == b"WAVE":
        return read_wav(path, max_seconds)
    if head[:4] == b"RIFF":
        raise AudioError(f"{path}: a RIFF file but not WAVE audio")
    return _load_with_aud(path, max_seconds)


def _import_aud():
    """Blender's aud: importable inside Blender, and beside the bpy wheel after `import bpy`."""
    try:
        return importlib.import_module("aud")
    except ImportError:
        pass
    try:
        importlib.import_module("bpy")
        return importlib.import_module("aud")
    except ImportError:
        return None


def _load_with_aud(path, max_seconds=None):
    aud = _import_aud()  # optional platform decoder, not a dependency
    if aud is None:
        raise AudioError(f"{path}: not a WAV file; mp3/ogg/flac are decoded by Blender's 'aud' module, "
                         "which is not available here (run inside Blender or install the bpy wheel)")
    limit = MAX_SECONDS if max_seconds is None else min(float(max_seconds), MAX_SECONDS)
    try:
        snd = aud.Sound(path)
        rate, channels = snd.specs
        if rate <= 0:
            raise AudioError(f"{path}: audio has no samples")
        if snd.length > MAX_SECONDS * rate and max_seconds is None:
            raise AudioError(f"{path}: longer than the {MAX_SECONDS // 3600} hours this reader accepts")
        # aud mixes to mono and stops at the limit while decoding: no full-length multichannel copy
        data = np.asarray(snd.limit(0.0, limit).rechannel(1).data(), dtype=np.float32)
    except AudioError:
        raise
    except Exception as e:  # noqa: BLE001 - aud raises its own AUDError; any failure means undecodable
        raise AudioError(f"{path}: cannot decode audio ({e})") from None
    if data.ndim != 2 or data.shape[0] == 0:
        raise AudioError(f"{path}: audio has no samples")
    x = data[:, 0]
    if not np.all(np.isfinite(x)):
        raise AudioError(f"{path}: audio contains non-finite samples")
    return np.ascontiguousarray(x), float(rate)


_KINDS = {(1, 8): "u1", (1, 16): "<i2", (1, 24): "i24", (1, 32): "<i4", (3, 32): "<f4", (3, 64): "<f8"}


def _wav_layout(f, total, name):
    """Scan the RIFF chunks of an open WAV: ((tag, ch, rate, bits), data offset, data bytes).
    fmt may come after data; a data chunk longer than the file is cut to what is there."""
    f.seek(12)
    pos, fmt, data = 12, None, None
    for _ in range(_MAX_CHUNKS):
        if pos + 8 > total or (fmt is not None and data is not None):
            break
        f.seek(pos)
        hdr = f.read(8)
        cid, size = hdr[:4], struct.unpack("<I", hdr[4:8])[0]
        if cid == b"fmt ":
            body = f.read(min(size, 64))
            if len(body) < 16:
                raise AudioError(f"{name}: truncated fmt chunk")
            tag, ch, rate, _, _, bits = struct.unpack("<HHIIHH", body[:16])
            if tag == 0xFFFE and len(body) >= 26:  # WAVE_FORMAT_EXTENSIBLE: real tag in the GUID
                tag = struct.unpack("<H", body[24:26])[0]
            fmt = (tag, ch, rate, bits)
        elif cid == b"data":
            data = (pos + 8, max(0, min(size, total - pos - 8)))
        pos += 8 + size + (size & 1)
    if fmt is None:
        raise AudioError(f"{name}: WAV has no fmt chunk")
    if data is None:
        raise AudioError(f"{name}: WAV has no data chunk")
    return fmt, data[0], data[1]


def read_wav(path, max_seconds=None):
    """A WAV file -> (mono float32, rate), converted CHUNK_FRAMES at a time (bounded memory)."""
    try:
        with open(path, "rb") as f:
            total = os.fstat(f.fileno()).st_size
            return _read_wav(f, total, path, max_seconds)
    except OSError as e:
        raise AudioError(f"{path}: cannot read ({e.strerror})") from None


def parse_wav(raw, name="<wav>", max_seconds=None):
    """WAV bytes in memory -> (mono float32, rate) (the same reader as read_wav)."""
    if len(raw) < 12 or raw[:4] != b"RIFF" or raw[8:12] != b"WAVE":
        raise AudioError(f"{name}: not a RIFF/WAVE file")
    return _read_wav(io.BytesIO(raw), len(raw), name, max_seconds)


def _read_wav(f, total, name, max_seconds):
    f.seek(0)
    head = f.read(12)
    if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"WAVE":
        raise AudioError(f"{name}: not a RIFF/WAVE file")
    (tag, ch, rate, bits), offset, nbytes = _wav_layout(f, total, name)
    if ch < 1 or ch > 64 or rate < 1000 or rate > 768000:
        raise AudioError(f"{name}: unsupported WAV ({ch} channels, {rate} Hz)")
    kind = _KINDS.get((tag, bits))
    if kind is None:
        raise AudioError(f"{name}: unsupported WAV encoding (format {tag}, {bits} bits); use PCM or float")
    width = bits // 8
    n = nbytes // (width * ch)
    if n == 0:
        raise AudioError(f"{name}: WAV has no samples")
    if max_seconds is None and n / rate > MAX_SECONDS:
        raise AudioError(f"{name}: longer than the {MAX_SECONDS // 3600} hours this reader accepts "
                         f"({n / rate / 3600:.1f} h)")
    limit = MAX_SECONDS if max_seconds is None else min(float(max_seconds), MAX_SECONDS)
    n = min(n, max(1, int(np.ceil(limit * rate))))
    out = np.empty(n, np.float32)
    f.seek(offset)
    for a in range(0, n, CHUNK_FRAMES):
        m = min(CHUNK_FRAMES, n - a)
        buf = f.read(m * width * ch)
        m = len(buf) // (width * ch)
        out[a:a + m] = _to_mono(buf[:m * width * ch], kind, bits, ch)
        if m < min(CHUNK_FRAMES, n - a):
            raise AudioError(f"{name}: WAV data ends early")
    if not np.all(np.isfinite(out)):
        raise AudioError(f"{name}: WAV contains non-finite samples")
    return out, float(rate)


def _to_mono(buf, kind, bits, ch):
    """Interleaved sample bytes -> mono float32 in [-1, 1]."""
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
    return x.reshape(-1, ch).mean(axis=1, dtype=np.float32) if ch > 1 else x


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
