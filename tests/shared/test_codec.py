from __future__ import annotations

import msgpack
import numpy as np
import pytest

from shared import codec

DTYPES = [np.bool_, np.uint8, np.int8, np.uint16, np.int16, np.uint32, np.int32, np.uint64,
          np.int64, np.float16, np.float32, np.float64]


@pytest.mark.parametrize("dtype", DTYPES)
def test_round_trip_every_dtype(dtype):
    rng = np.random.default_rng(3)
    a = (rng.random((7, 5)) * 100).astype(dtype)
    out = codec.unpack(codec.pack({"a": a}))["a"]
    assert out.dtype == a.dtype and out.shape == (7, 5)
    np.testing.assert_array_equal(out, a)


def test_megabyte_array_round_trip_without_copy_on_decode():
    a = np.arange(1 << 18, dtype=np.float32)  # 1 MiB
    blob = codec.pack({"a": a})
    assert len(blob) < a.nbytes + 64
    out = codec.unpack(blob)["a"]
    np.testing.assert_array_equal(out, a)
    # A view over the received buffer, not a fresh allocation: read-only and not owning data.
    assert not out.flags.owndata and not out.flags.writeable


@pytest.mark.parametrize("shape", [(0,), (0, 2), (3, 0, 4)])
def test_empty_arrays(shape):
    a = np.zeros(shape, np.float64)
    out = codec.unpack(codec.pack([a]))[0]
    assert out.shape == shape and out.dtype == np.float64


def test_non_contiguous_and_scalars():
    a = np.arange(20, dtype=np.int32).reshape(4, 5)[:, ::2]
    tree = codec.unpack(codec.pack({"a": a, "n": np.float32(1.5), "t": (1, 2), "s": "x", "b": b"\x00"}))
    np.testing.assert_array_equal(tree["a"], a)
    assert tree["n"] == 1.5 and tree["t"] == [1, 2] and tree["s"] == "x" and tree["b"] == b"\x00"


def test_refuses_object_and_complex_arrays():
    with pytest.raises(TypeError):
        codec.pack(np.zeros(3, np.complex64))
    with pytest.raises(TypeError):
        codec.pack(np.array([object()]))


def test_malformed_inputs_raise_codec_error():
    with pytest.raises(codec.CodecError):
        codec.unpack(b"\xc1")  # never-used msgpack byte
    head = msgpack.packb(["<f4", [4]])
    short = msgpack.packb(msgpack.ExtType(codec.NDARRAY_EXT, head + b"\x00" * 12))
    with pytest.raises(codec.CodecError, match="needs 16"):
        codec.unpack(short)  # body shorter than shape x itemsize
    odd = msgpack.packb(msgpack.ExtType(codec.NDARRAY_EXT, msgpack.packb(["|O", [1]]) + b"\x00" * 8))
    with pytest.raises(codec.CodecError, match="not allowed"):
        codec.unpack(odd)
