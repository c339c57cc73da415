"""msgpack wire format with numpy arrays.

An array travels as a msgpack ext type (code :data:`NDARRAY_EXT`) whose body is a small msgpack
header ``[dtype.str, shape]`` followed by the raw C-order bytes. Decoding returns a read-only
``np.frombuffer`` view over the received buffer: no copy on the hot path.
"""

from __future__ import annotations

import math

import msgpack
import numpy as np

NDARRAY_EXT = 42

# The dtypes a message may carry; anything else is refused on both sides.
ALLOWED_DTYPES = frozenset(
    np.dtype(t).str
    for t in (
        np.bool_, np.uint8, np.int8, np.uint16, np.int16, np.uint32, np.int32,
        np.uint64, np.int64, np.float16, np.float32, np.float64,
    )
)


class CodecError(ValueError):
    """A payload that is not well-formed msgpack of this wire format."""


def _default(obj):
    if isinstance(obj, np.ndarray):
        if obj.dtype.str not in ALLOWED_DTYPES:
            raise TypeError(f"numpy dtype {obj.dtype} is not allowed on the wire")
        arr = np.ascontiguousarray(obj)
        head = msgpack.packb([arr.dtype.str, list(arr.shape)])
        return msgpack.ExtType(NDARRAY_EXT, head + arr.tobytes())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"cannot encode {type(obj).__name__}")


def _ext_hook(code: int, data: bytes):
    if code != NDARRAY_EXT:
        return msgpack.ExtType(code, data)
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(data)
    try:
        dtype_str, shape = unpacker.unpack()
    except Exception as exc:
        raise CodecError(f"bad array header: {exc}") from exc
    if dtype_str not in ALLOWED_DTYPES:
        raise CodecError(f"array dtype {dtype_str!r} is not allowed")
    if not isinstance(shape, list) or not all(isinstance(s, int) and s >= 0 for s in shape):
        raise CodecError(f"bad array shape {shape!r}")
    offset = unpacker.tell()
    dtype = np.dtype(dtype_str)
    count = math.prod(shape)
    if len(data) - offset != count * dtype.itemsize:
        raise CodecError(
            f"array body has {len(data) - offset} bytes, shape {shape} of {dtype_str} needs "
            f"{count * dtype.itemsize}"
        )
    view = memoryview(data)[offset:]
    return np.frombuffer(view, dtype=dtype, count=count).reshape(shape)


def pack(obj) -> bytes:
    """Encode a tree of dicts, lists, scalars, strings, bytes and numpy arrays."""
    return msgpack.packb(obj, default=_default, use_bin_type=True)


def unpack(data: bytes | bytearray | memoryview):
    """Decode what :func:`pack` produced; raises :class:`CodecError` on malformed input."""
    try:
        return msgpack.unpackb(data, ext_hook=_ext_hook, raw=False, strict_map_key=True)
    except CodecError:
        raise
    except Exception as exc:
        raise CodecError(f"malformed msgpack: {exc}") from exc
