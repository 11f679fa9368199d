"""A small Standard MIDI File reader: note onsets (seconds, honouring the tempo map) and
velocities, enough for the MIDI melody line. Malformed files raise MidiError naming the file.
"""
import os
import struct

import numpy as np

from .errors import MidiError

_MAX_EVENTS = 2_000_000
MAX_TEMPO_EVENTS = 100_000   # a real song has a few hundred at most (rubato: a few thousand)
MAX_SECONDS = 3 * 3600       # as audio.MAX_SECONDS: the longest song read


def read_notes(path):
    """path -> (onset times in seconds, velocities 1..127), sorted by time."""
    path = os.fspath(path)
    return parse_notes(_read(path), path)


def _read(path):
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError as e:
        raise MidiError(f"{path}: cannot read ({e.strerror})") from None


def _varlen(raw, pos, name):
    value = 0
    for _ in range(4):
        if pos >= len(raw):
            raise MidiError(f"{name}: truncated variable-length number")
        b = raw[pos]
        pos += 1
        value = (value << 7) | (b & 0x7F)
        if not b & 0x80:
            return value, pos
    raise MidiError(f"{name}: variable-length number too long")


def parse_notes(raw, name="<midi>"):
    """MIDI bytes -> (onset times in seconds, velocities), sorted by time."""
    notes, tempos, _, tpq, fixed = _parse(raw, name)
    times = _ticks_to_seconds([t for t, _ in notes], tempos, tpq, fixed)
    if times[-1] > MAX_SECONDS:
        raise MidiError(f"{name}: a note at {times[-1] / 3600:.1f} h; this reader accepts songs of up to "
                        f"{MAX_SECONDS // 3600} hours")
    return times, [v for _, v in notes]


def read_beats(path):
    """path -> core.beats.Beats from the file's tempo map and time signature (its first one: beats
    of the signature's note value, bars of its numerator), over the song's notes."""
    path = os.fspath(path)
    return parse_beats(_read(path), path)


def parse_beats(raw, name="<midi>"):
    from .beats import Beats, fold_tempo
    notes, tempos, sigs, tpq, fixed = _parse(raw, name)
    num, den = sigs[0][1:] if sigs else (4, 4)
    last = notes[-1][0]
    if fixed is not None:        # SMPTE time: no tempo map, a 120 BPM grid in quarter notes
        step_s = 0.5 * 4.0 / den
        end = last * fixed
        times = list(np.arange(0.0, end + step_s, step_s))
    else:
        step = tpq * 4 // den if tpq * 4 >= den else 1
        n = min(last // step + 1, MAX_BEATS)
        times = _ticks_to_seconds([k * step for k in range(n + 1)], tempos, tpq, None)
    times = np.asarray(times, np.float64)
    if times[-1] > MAX_SECONDS:
        raise MidiError(f"{name}: beats past {MAX_SECONDS // 3600} hours")
    tempo = 60.0 / float(np.median(np.diff(times))) if len(times) > 1 else 120.0
    bpm, folded = fold_tempo(tempo)
    return Beats(times, bpm, int(num), True, times[::max(1, int(num))].copy(),
                 f"tempo {tempo:.0f} BPM folded to {bpm:.0f} BPM for the dance" if folded else "")


MAX_BEATS = 200_000     # 3 hours at 1,000 BPM


def _parse(raw, name):
    """-> (notes [(tick, velocity)], tempos [(tick, us per quarter)], time signatures
    [(tick, numerator, denominator)], ticks per quarter or None, seconds per tick for SMPTE or None)."""
    if len(raw) < 14 or raw[:4] != b"MThd":
        raise MidiError(f"{name}: not a MIDI file (no MThd header)")
    hlen, fmt, ntrk, div = struct.unpack(">IHHH", raw[4:14])
    if hlen < 6 or fmt > 2 or ntrk == 0:
        raise MidiError(f"{name}: bad MIDI header")
    if div & 0x8000:
        fps = 256 - (div >> 8)
        tpf = div & 0xFF
        if fps == 0 or tpf == 0:
            raise MidiError(f"{name}: bad SMPTE time division")
        sec_per_tick_fixed = 1.0 / (fps * tpf)
        tpq = None
    else:
        tpq = div
        if tpq == 0:
            raise MidiError(f"{name}: zero ticks per quarter note")
        sec_per_tick_fixed = None
    pos = 8 + hlen
    notes, tempos, sigs = [], [], []  # default tempo 120 BPM until a tempo event, 4/4
    n_events = 0
    for _ in range(ntrk):
        if pos + 8 > len(raw):
            raise MidiError(f"{name}: truncated (missing track)")
        if raw[pos:pos + 4] != b"MTrk":
            raise MidiError(f"{name}: expected MTrk at byte {pos}")
        size = struct.unpack(">I", raw[pos + 4:pos + 8])[0]
        end = min(len(raw), pos + 8 + size)
        p = pos + 8
        tick, status = 0, None
        while p < end:
            n_events += 1
            if n_events > _MAX_EVENTS:
                raise MidiError(f"{name}: too many events")
            delta, p = _varlen(raw, p, name)
            tick += delta
            if p >= end:
                raise MidiError(f"{name}: truncated event")
            b = raw[p]
            if b == 0xFF:  # meta
                if p + 2 > end:
                    raise MidiError(f"{name}: truncated meta event")
                mtype = raw[p + 1]
                ln, p = _varlen(raw, p + 2, name)
                data = raw[p:p + ln]
                if len(data) < ln:
                    raise MidiError(f"{name}: truncated meta event")
                p += ln
                if mtype == 0x58 and ln >= 2 and data[0] > 0 and data[1] <= 6:
                    sigs.append((tick, int(data[0]), 1 << int(data[1])))
                if mtype == 0x51 and ln == 3:
                    tempos.append((tick, max(1, int.from_bytes(data, "big"))))
                    if len(tempos) > MAX_TEMPO_EVENTS:
                        raise MidiError(f"{name}: more than {MAX_TEMPO_EVENTS} tempo events")
                elif mtype == 0x2F:
                    break
                continue
            if b in (0xF0, 0xF7):  # sysex
                ln, p = _varlen(raw, p + 1, name)
                p += ln
                continue
            if b & 0x80:
                status = b
                p += 1
            elif status is None:
                raise MidiError(f"{name}: running status without a status byte")
            kind = status & 0xF0
            nbytes = 1 if kind in (0xC0, 0xD0) else 2
            if p + nbytes > end:
                raise MidiError(f"{name}: truncated channel event")
            if kind == 0x90 and raw[p + 1] > 0:
                notes.append((tick, min(127, raw[p + 1] & 0x7F)))
            p += nbytes
        pos += 8 + size
    if not notes:
        raise MidiError(f"{name}: MIDI file has no notes")
    tempos.sort(key=lambda e: e[0])  # stable: events at one tick keep file order
    sigs.sort(key=lambda e: e[0])
    notes.sort()
    return notes, tempos, sigs, tpq, sec_per_tick_fixed


def _ticks_to_seconds(ticks, tempos, tpq, sec_per_tick_fixed):
    """Sorted note ticks -> seconds through the tempo map (tempos sorted by tick; 120 BPM before the
    first): one pass over both, O(notes + tempo events)."""
    if sec_per_tick_fixed is not None:
        return [t * sec_per_tick_fixed for t in ticks]
    out, i = [], 0
    s, last_tick, us = 0.0, 0, 500000
    for t in ticks:
        while i < len(tempos) and tempos[i][0] < t:   # tempo changes before this note
            tt, tempo = tempos[i]
            s += (tt - last_tick) * us / 1e6 / tpq
            last_tick, us = tt, tempo
            i += 1
        out.append(s + (t - last_tick) * us / 1e6 / tpq)
    return out


def varlen(v):
    """A MIDI variable-length quantity: 7 bits a byte, high bit set on all but the last."""
    out = [v & 0x7F]
    v >>= 7
    while v:
        out.insert(0, (v & 0x7F) | 0x80)
        v >>= 7
    return bytes(out)


def write_notes(path, notes, tpq=480, tempo_us=500000):
    """Write a format-0 MIDI file from (start_s, duration_s, channel, pitch, velocity) tuples."""
    ev = []
    for start, dur, ch, pitch, vel in notes:
        ev.append((int(round(start * 1e6 / tempo_us * tpq)), 1, 0x90 | ch, pitch, vel))
        ev.append((int(round((start + dur) * 1e6 / tempo_us * tpq)), 0, 0x80 | ch, pitch, 0))
    ev.sort()

    body = b"\x00\xff\x51\x03" + tempo_us.to_bytes(3, "big")
    last = 0
    for tick, _, st, a, b in ev:
        body += varlen(tick - last) + bytes([st, a, b])
        last = tick
    body += b"\x00\xff\x2f\x00"
    data = b"MThd" + struct.pack(">IHHH", 6, 0, 1, tpq) + b"MTrk" + struct.pack(">I", len(body)) + body
    with open(path, "wb") as f:
        f.write(data)
