"""A raw C3D writer for the tests: header, parameter section and data block byte by byte.

ezc3d and the ``c3d`` package write only consistent files. Exporters in the field do not: a
float ``POINT:FRAMES``, 32-bit frame numbers in ``TRIAL``, a header scale that disagrees with
``POINT:SCALE``, Windows-1252 label bytes. This writes those on purpose; the tests cross-read
what it writes with the ``c3d`` package.
"""

from __future__ import annotations

import struct

import numpy as np

__all__ = ["write"]

_GROUPS = {"POINT": 1, "ANALOG": 2, "TRIAL": 3, "EVENT": 4, "SUBJECTS": 5}


class _Words:
    def __init__(self, proc: int) -> None:
        self.proc = proc
        self.e = ">" if proc == 86 else "<"

    def f32(self, x) -> bytes:
        return struct.pack(self.e + "f", float(x))

    def u16(self, x) -> bytes:
        return struct.pack(self.e + "H", int(x) & 0xFFFF)


def _record(w: _Words, gid: int, name: str, body: bytes) -> bytes:
    nm = name.encode("latin-1")
    return struct.pack("<bb", len(nm), gid) + nm + w.u16(len(body) + 2) + body


def _values(w: _Words, typ: int, vals) -> bytes:
    if typ == -1:
        return vals
    if typ == 1:
        return bytes(int(v) & 0xFF for v in vals)
    if typ == 2:
        return b"".join(w.u16(v) for v in vals)
    return b"".join(w.f32(v) for v in vals)


def _strings(labels) -> tuple[bytes, list[int]]:
    bs = [s.encode("latin-1") if isinstance(s, str) else s for s in labels]
    width = max(1, max(len(b) for b in bs))
    return b"".join(b.ljust(width, b" ") for b in bs), [width, len(bs)]


def write(path, pos, labels, *, rate=60.0, units="mm", first=1, scale=-1.0, header_scale=None,
          point_frames=None, header_last=None, extra=(), proc=84) -> None:
    """Write ``pos (F, m, 3)`` (file units; NaN is a gap, residual -1) as a C3D of processor type
    ``proc``: 84 Intel (little-endian), 86 MIPS (big-endian).

    ``point_frames``: ``(type, values)`` of ``POINT:FRAMES`` (default int16 ``[F]``);
    ``header_scale``: the header's copy of the scale (default ``scale``); ``header_last``: the
    header's last frame (default ``first + F - 1``, capped at 65535); ``extra``: more parameters
    as ``(group, name, type, dims, values)``; ``labels`` may hold bytes.
    """
    if proc not in (84, 86):
        raise ValueError(f"proc must be 84 (Intel) or 86 (MIPS), got {proc}")
    w = _Words(proc)
    F, m, _ = pos.shape
    params = [("POINT", "USED", 2, [], [m])]
    typ, vals = point_frames if point_frames else (2, [F])
    params += [("POINT", "FRAMES", typ, [], vals), ("POINT", "SCALE", 4, [], [scale]),
               ("POINT", "RATE", 4, [], [rate]), ("POINT", "DATA_START", 2, [], [0])]
    d, dims = _strings(labels)
    params.append(("POINT", "LABELS", -1, dims, d))
    d, dims = _strings([units])
    params += [("POINT", "UNITS", -1, [dims[0]], d), ("ANALOG", "USED", 2, [], [0]), *extra]

    def section(dstart: int) -> bytes:
        out = bytearray(b"\x01\x50\x00\x00")
        for g in sorted({p[0] for p in params}, key=_GROUPS.get):
            out += _record(w, -_GROUPS[g], g, b"\x00")
        last_at = 0
        for g, n, t, dm, v in params:
            v = [dstart] if (g, n) == ("POINT", "DATA_START") else v
            last_at = len(out)
            out += _record(w, _GROUPS[g], n, struct.pack("<bB", t, len(dm)) + bytes(dm) + _values(w, t, v) + b"\x00")
        nl = out[last_at]
        out[last_at + 2 + nl : last_at + 4 + nl] = w.u16(0)  # the last record links to 0
        nblocks = (len(out) + 511) // 512
        out[2], out[3] = nblocks, proc
        return bytes(out) + b"\x00" * (nblocks * 512 - len(out))

    dstart = 2 + len(section(0)) // 512
    params_bytes = section(dstart)
    h = bytearray(512)
    h[0], h[1] = 2, 0x50
    h[2:4], h[4:6], h[6:8] = w.u16(m), w.u16(0), w.u16(first)
    h[8:10] = w.u16(min(first + F - 1, 0xFFFF) if header_last is None else header_last)
    h[10:12] = w.u16(10)
    h[12:16] = w.f32(scale if header_scale is None else header_scale)
    h[16:18], h[18:20], h[20:24] = w.u16(dstart), w.u16(0), w.f32(rate)
    gap = np.isnan(pos).any(-1)
    fourth = np.where(gap, -1.0, 0.0)[..., None]
    p = np.where(gap[..., None], 0.0, pos)
    if scale < 0:
        data = np.concatenate([p, fourth], -1).reshape(F, 4 * m).astype(w.e + "f4").tobytes()
    else:
        data = np.concatenate([np.round(p / scale), fourth], -1).reshape(F, 4 * m).astype(w.e + "i2").tobytes()
    data += b"\x00" * ((-len(data)) % 512)
    with open(path, "wb") as fh:
        fh.write(bytes(h) + params_bytes + data)
