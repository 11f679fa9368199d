"""BVH read and write. Reading is generic (any hierarchy, any Euler channel order); writing
writes a Motion on the dance skeleton in core's units (metres, Y-up), which Blender's BVH
importer reads. Malformed files raise BVHError naming the file and the line.
"""
import gzip
import io

import numpy as np

from . import outputs, quat
from .errors import BVHError

_MAX_JOINTS = 1024
_MAX_FRAMES = 10_000_000


class BVHData:
    """A parsed BVH: names, parents (J,), offsets (J, 3), local rotations (F, J, 4),
    root positions (F, 3) in the file's units, frame_time in seconds, end-site offsets by joint."""

    def __init__(self, names, parents, offsets, rotations, root_pos, frame_time, end_sites, positions=None):
        self.names = names
        self.parents = np.asarray(parents)
        self.offsets = np.asarray(offsets, dtype=np.float64)
        self.rotations = rotations
        self.root_pos = root_pos
        self.frame_time = frame_time
        self.end_sites = end_sites
        self.joint_positions = positions  # (F, J, 3) when a non-root joint has position channels

    @property
    def fps(self):
        return 1.0 / self.frame_time

    def fk(self):
        """World positions (F, J, 3) and rotations (F, J, 4), in the file's units and axes."""
        F, J = self.rotations.shape[:2]
        gp = np.zeros((F, J, 3))
        gr = np.zeros((F, J, 4))
        for j in range(J):
            p = self.parents[j]
            local_off = self.offsets[j] if self.joint_positions is None else self.joint_positions[:, j]
            if p < 0:
                gr[:, j] = self.rotations[:, j]
                gp[:, j] = self.root_pos + self.offsets[j]
            else:
                gr[:, j] = quat.mul(gr[:, p], self.rotations[:, j])
                gp[:, j] = gp[:, p] + quat.rotate(gr[:, p], np.broadcast_to(local_off, (F, 3)))
        return gp, gr


def _open_text(path):
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as e:
        raise BVHError(f"{path}: cannot read ({e.strerror})") from None
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError, gzip.BadGzipFile) as e:
            raise BVHError(f"{path}: corrupt gzip ({e})") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def read(path):
    """Parse a .bvh (or gzip-compressed .bvh.gz) file -> BVHData."""
    return parse(_open_text(path), str(path))


def parse(text, name="<bvh>"):
    lines = text.splitlines()
    pos = [0]

    def err(msg, line=None):
        ln = pos[0] if line is None else line
        return BVHError(f"{name}, line {ln}: {msg}")

    def next_tokens():
        while pos[0] < len(lines):
            toks = lines[pos[0]].split()
            pos[0] += 1
            if toks:
                return toks
        raise err("unexpected end of file")

    def num(tok):
        try:
            v = float(tok)
        except ValueError:
            raise err(f"expected a number, got {tok[:20]!r}") from None
        if not np.isfinite(v):
            raise err("non-finite number")
        return v

    toks = next_tokens()
    if toks[0].upper() != "HIERARCHY":
        raise err("missing HIERARCHY")
    names, parents, offsets, channels, end_sites = [], [], [], [], {}
    stack = []
    toks = next_tokens()
    if toks[0].upper() != "ROOT" or len(toks) < 2:
        raise err("expected ROOT <name>")
    current_name = " ".join(toks[1:])
    pending_end = False
    while True:
        if current_name is not None:
            if len(names) >= _MAX_JOINTS:
                raise err("too many joints")
            names.append(current_name)
            parents.append(stack[-1] if stack else -1)
            if next_tokens() != ["{"]:
                raise err("expected '{'")
            t = next_tokens()
            if t[0].upper() != "OFFSET" or len(t) != 4:
                raise err("expected OFFSET x y z")
            offsets.append([num(v) for v in t[1:]])
            t = next_tokens()
            if t[0].upper() != "CHANNELS" or len(t) < 2:
                raise err("expected CHANNELS")
            try:
                n = int(t[1])
            except ValueError:
                raise err("bad channel count") from None
            chans = t[2:]
            valid = {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"}
            if n != len(chans) or n > 6 or any(c not in valid for c in chans) or len(set(chans)) != n:
                raise err(f"bad CHANNELS line {' '.join(t)[:60]!r}")
            rots = [c for c in chans if c.endswith("rotation")]
            if len(rots) not in (0, 3):
                raise err("a joint needs 0 or 3 rotation channels")
            channels.append(chans)
            stack.append(len(names) - 1)
            current_name = None
        t = next_tokens()
        key = t[0].upper()
        if key == "JOINT":
            if len(t) < 2:
                raise err("JOINT without a name")
            current_name = " ".join(t[1:])
        elif key == "END":
            if next_tokens() != ["{"]:
                raise err("expected '{' after End Site")
            t = next_tokens()
            if t[0].upper() != "OFFSET" or len(t) != 4:
                raise err("expected OFFSET in End Site")
            if not stack:
                raise err("End Site outside a joint")
            end_sites[names[stack[-1]]] = [num(v) for v in t[1:]]
            if next_tokens() != ["}"]:
                raise err("expected '}' closing End Site")
        elif key == "}":
            if not stack:
                raise err("unbalanced '}'")
            stack.pop()
            if not stack:
                break
        else:
            raise err(f"unexpected {t[0][:20]!r} in HIERARCHY")
    del pending_end
    t = next_tokens()
    if t[0].upper() != "MOTION":
        raise err("expected MOTION")
    t = next_tokens()
    if t[0].rstrip(":").upper() != "FRAMES" or len(t) != 2:
        raise err("expected 'Frames: N'")
    try:
        n_frames = int(t[1])
    except ValueError:
        raise err("bad frame count") from None
    if not 0 < n_frames <= _MAX_FRAMES:
        raise err(f"frame count {n_frames} out of range")
    t = next_tokens()
    if len(t) != 3 or t[0].upper() != "FRAME" or t[1].rstrip(":").upper() != "TIME":
        raise err("expected 'Frame Time: dt'")
    frame_time = num(t[2])
    if not 0 < frame_time < 10:
        raise err(f"frame time {frame_time} out of range")
    n_ch = sum(len(c) for c in channels)
    first_line = pos[0] + 1
    body = lines[pos[0]:pos[0] + n_frames]
    if len(body) < n_frames:
        raise err(f"file says {n_frames} frames but has {len(body)}", line=len(lines))
    try:
        data = np.loadtxt(io.StringIO("\n".join(body)), dtype=np.float64, ndmin=2)
    except ValueError:
        for i, ln in enumerate(body):
            vals = ln.split()
            if len(vals) != n_ch:
                raise err(f"expected {n_ch} values, got {len(vals)}", line=first_line + i) from None
            try:
                [float(v) for v in vals]
            except ValueError:
                raise err("non-numeric value in motion data", line=first_line + i) from None
        raise err("unreadable motion data") from None
    if data.shape != (n_frames, n_ch):
        for i, ln in enumerate(body):
            if len(ln.split()) != n_ch:
                raise err(f"expected {n_ch} values, got {len(ln.split())}", line=first_line + i)
        raise err("motion data has the wrong shape")
    if not np.all(np.isfinite(data)):
        bad = int(np.argmax(~np.all(np.isfinite(data), axis=1)))
        raise err("non-finite value in motion data", line=first_line + bad)

    J = len(names)
    rotations = np.zeros((n_frames, J, 4))
    positions = np.broadcast_to(np.asarray(offsets), (n_frames, J, 3)).copy()
    has_joint_pos = False
    col = 0
    for j, chans in enumerate(channels):
        rot_cols, rot_order = [], ""
        for c in chans:
            if c.endswith("position"):
                positions[:, j, "XYZ".index(c[0])] = data[:, col]
                if j > 0:
                    has_joint_pos = True
            else:
                rot_cols.append(col)
                rot_order += c[0]
            col += 1
        if rot_cols:
            rotations[:, j] = quat.from_euler_degrees(data[:, rot_cols], rot_order)
        else:
            rotations[:, j, 0] = 1.0
    root_has_pos = any(c.endswith("position") for c in channels[0])
    root_pos = positions[:, 0] - np.asarray(offsets[0]) if root_has_pos else np.zeros((n_frames, 3))
    return BVHData(names, parents, offsets, rotations, root_pos, frame_time, end_sites,
                   positions if has_joint_pos else None)


def write(path, skel, local_rot, root_pos, fps, order="ZXY"):
    """Write a motion on `skel` to BVH: local_rot (F, J, 4), root_pos (F, 3) metres, Y-up.
    Missing folders are made; the file lands whole (outputs.atomic_write)."""
    F, J = local_rot.shape[:2]
    children = {j: [] for j in range(J)}
    for j in range(1, J):
        children[int(skel.parents[j])].append(j)
    out = ["HIERARCHY"]
    chan_rot = " ".join(a + "rotation" for a in order)

    def emit(j, depth):
        ind = "\t" * depth
        kind = "ROOT" if j == 0 else "JOINT"
        out.append(f"{ind}{kind} {skel.names[j]}")
        out.append(f"{ind}{{")
        o = skel.offsets[j]
        out.append(f"{ind}\tOFFSET {o[0]:.6f} {o[1]:.6f} {o[2]:.6f}")
        if j == 0:
            out.append(f"{ind}\tCHANNELS 6 Xposition Yposition Zposition {chan_rot}")
        else:
            out.append(f"{ind}\tCHANNELS 3 {chan_rot}")
        for c in children[j]:
            emit(c, depth + 1)
        if not children[j]:
            tip = skel.tips.get(skel.names[j], np.array([0.0, 0.05, 0.0]))
            out.append(f"{ind}\tEnd Site")
            out.append(f"{ind}\t{{")
            out.append(f"{ind}\t\tOFFSET {tip[0]:.6f} {tip[1]:.6f} {tip[2]:.6f}")
            out.append(f"{ind}\t}}")
        out.append(f"{ind}}}")

    emit(0, 0)
    out.append("MOTION")
    out.append(f"Frames: {F}")
    out.append(f"Frame Time: {1.0 / fps:.10f}")
    order_dfs = []

    def dfs(j):
        order_dfs.append(j)
        for c in children[j]:
            dfs(c)

    dfs(0)
    eul = quat.to_euler_degrees(local_rot[:, order_dfs], order)  # (F, J, 3)
    eul = np.unwrap(np.deg2rad(eul), axis=0)
    eul = np.rad2deg(eul)
    rows = np.concatenate([root_pos, eul.reshape(F, -1)], axis=1)
    buf = io.StringIO()
    np.savetxt(buf, rows, fmt="%.6f")
    with outputs.atomic_write(path, makedirs=True) as f:
        f.write("\n".join(out) + "\n" + buf.getvalue())
