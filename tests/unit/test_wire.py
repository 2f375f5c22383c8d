"""The binary framing between the coordinator and the YADE server (adapters/wire.py): a round trip keeps
every array exactly (dtype, shape, values), whatever the reader's chunking."""
import struct

import numpy as np
import pytest

from adapters import wire


def chunked_reader(data: bytes, chunk: int):
    """read_exact over ``data`` that hands out at most ``chunk`` bytes per underlying read."""
    pos = 0

    def read_exact(n):
        nonlocal pos
        out = b""
        while len(out) < n:
            take = min(chunk, n - len(out))
            piece = data[pos:pos + take]
            if not piece:
                raise EOFError
            out += piece
            pos += len(piece)
        return out
    return read_exact


ARRAYS = [np.array([1.5, -np.inf, np.nan, 1e-300]), np.arange(12, dtype=np.int64).reshape(3, 4) - 6,
          np.array([[True, False], [False, True]]), np.zeros((0, 3)), np.zeros((2, 0, 2), bool),
          np.arange(24.0).reshape(2, 3, 4)[:, ::2, 1:]]


@pytest.mark.parametrize("chunk", [1, 7, 1 << 20])
def test_round_trip_keeps_dtype_shape_and_bits(chunk):
    data = wire.pack("advance", ARRAYS)
    assert struct.unpack("<Q", data[:8])[0] == len(data) - 8
    word, back = wire.read_message(chunked_reader(data, chunk))
    assert word == "advance" and len(back) == len(ARRAYS)
    for a, b in zip(ARRAYS, back):
        a = np.asarray(a)
        assert b.dtype == a.dtype and b.shape == a.shape
        assert a.tobytes() == np.ascontiguousarray(b).tobytes()


def test_other_dtypes_are_widened_a_bare_word_has_no_arrays_and_scalars_become_arrays():
    word, (f, i) = wire.unpack(wire.pack("setup", [np.array([0.1], np.float32), np.array([3, -4], np.int32)])[8:])
    assert word == "setup" and f.dtype == np.float64 and f[0] == np.float32(0.1)
    assert i.dtype == np.int64 and i.tolist() == [3, -4]
    assert wire.unpack(wire.pack("quit")[8:]) == ("quit", [])
    # a scalar travels as a one-element array (the server's replies are arrays)
    assert wire.unpack(wire.pack("ok", [2.5])[8:])[1][0].shape == (1,)


def test_a_truncated_message_is_an_end_of_stream():
    data = wire.pack("advance", ARRAYS)
    with pytest.raises(EOFError):
        wire.read_message(chunked_reader(data[:-1], 64))
