"""Binary framing shared by the coordinator and the YADE server (plain numpy; works on numpy 1.24 and 2.x).

A message is: u32 length of a command word, the word (ASCII), u32 array count, then per array:
u8 dtype code (0 float64, 1 int64, 2 bool), u32 ndim, ndim x u64 shape, raw C-order bytes.
Nothing is pickled, so the two ends may run different Python and numpy versions.
"""
from __future__ import annotations

import struct

import numpy as np

_CODES = {0: np.float64, 1: np.int64, 2: np.bool_}
_OF = {np.dtype(np.float64): 0, np.dtype(np.int64): 1, np.dtype(np.bool_): 2}


def pack(word: str, arrays=()) -> bytes:
    w = word.encode("ascii")
    parts = [struct.pack("<I", len(w)), w, struct.pack("<I", len(arrays))]
    for a in arrays:
        a = np.asarray(a)
        if a.dtype not in _OF:
            a = a.astype(np.float64) if a.dtype.kind == "f" else a.astype(np.int64)
        a = np.ascontiguousarray(a)
        parts.append(struct.pack("<BI", _OF[a.dtype], a.ndim))
        parts.append(struct.pack(f"<{a.ndim}Q", *a.shape))
        parts.append(a.tobytes())
    body = b"".join(parts)
    return struct.pack("<Q", len(body)) + body


def unpack(body: bytes):
    off = 0
    (n,) = struct.unpack_from("<I", body, off)
    off += 4
    word = body[off:off + n].decode("ascii")
    off += n
    (count,) = struct.unpack_from("<I", body, off)
    off += 4
    arrays = []
    for _ in range(count):
        code, ndim = struct.unpack_from("<BI", body, off)
        off += 5
        shape = struct.unpack_from(f"<{ndim}Q", body, off)
        off += 8 * ndim
        dt = np.dtype(_CODES[code])
        size = int(np.prod(shape)) if ndim else 1
        arrays.append(np.frombuffer(body, dtype=dt, count=size, offset=off).reshape(shape).copy())
        off += size * dt.itemsize
    return word, arrays


def read_message(read_exact):
    """Read one framed message with ``read_exact(nbytes) -> bytes``."""
    (length,) = struct.unpack("<Q", read_exact(8))
    return unpack(read_exact(length))
