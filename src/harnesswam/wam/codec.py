"""msgpack with numpy arrays, wire-compatible with openpi-client's `msgpack_numpy` (also what LingBot-VA speaks).

An array travels as the map ``{b"__ndarray__": True, b"data": raw bytes, b"dtype": dtype.str, b"shape": [...]}``
and a numpy scalar as ``{b"__npgeneric__": True, b"data": item, b"dtype": dtype.str}``; everything else is plain
msgpack (str keys stay str). Object, void (structured) and complex dtypes are refused in both directions, nothing
is ever unpickled, and `unpack` refuses a message longer than `max_bytes` (default `MAX_MESSAGE_BYTES`) before
decoding it. Decoded arrays are read-only views of the message buffer, as openpi's are.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from harnesswam._optional import require
from harnesswam.errors import WAMProtocolError

MAX_MESSAGE_BYTES = 64 * 2**20  # 64 MiB: largest message `unpack` decodes (two 1024² RGB frames are 6 MiB)
REFUSED_KINDS = ("O", "V", "c")  # object, void/structured, complex: not portable, and object needs pickle


def _check_dtype(dtype: np.dtype, where: str) -> None:
    if dtype.kind in REFUSED_KINDS or dtype.hasobject:
        raise WAMProtocolError(f"{where}: dtype {dtype} is not allowed (object, void and complex arrays are refused)")


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        _check_dtype(obj.dtype, "pack")
        return {b"__ndarray__": True, b"data": np.ascontiguousarray(obj).tobytes(), b"dtype": obj.dtype.str,
                b"shape": list(obj.shape)}  # fmt: skip
    if isinstance(obj, np.generic):
        _check_dtype(obj.dtype, "pack")
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"pack: cannot encode {type(obj).__name__} {obj!r:.80}")


def _decode(obj: dict[Any, Any]) -> Any:
    if b"__ndarray__" in obj:
        dtype = _dtype(obj.get(b"dtype"))
        shape, data = obj.get(b"shape"), obj.get(b"data")
        if not isinstance(shape, list | tuple) or not all(type(n) is int and n >= 0 for n in shape):
            raise WAMProtocolError(f"unpack: an array's shape must be a list of non-negative ints, got {shape!r:.80}")
        if not isinstance(data, bytes):
            raise WAMProtocolError(f"unpack: an array's data must be bytes, got {type(data).__name__}")
        need = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if len(data) != need:
            raise WAMProtocolError(
                f"unpack: an array of shape {tuple(shape)} {dtype} needs {need} bytes, got {len(data)}"
            )
        return np.ndarray(buffer=data, dtype=dtype, shape=tuple(shape))
    if b"__npgeneric__" in obj:
        dtype = _dtype(obj.get(b"dtype"))
        try:
            return dtype.type(obj.get(b"data"))
        except (TypeError, ValueError, OverflowError) as exc:
            raise WAMProtocolError(f"unpack: bad numpy scalar of dtype {dtype}: {exc}") from None
    return obj


def _dtype(text: Any) -> np.dtype:
    if not isinstance(text, str):
        raise WAMProtocolError(f"unpack: an array's dtype must be a dtype string, got {text!r:.80}")
    try:
        dtype = np.dtype(text)
    except (TypeError, ValueError):
        raise WAMProtocolError(f"unpack: unknown dtype {text!r:.80}") from None
    _check_dtype(dtype, "unpack")
    return dtype


def pack(obj: Any) -> bytes:
    """`obj` (dicts, lists, str, numbers, bytes, numpy arrays and scalars) as one msgpack message."""
    msgpack = require("msgpack", "wam")
    return msgpack.packb(obj, default=_encode)


def unpack(data: bytes, max_bytes: int = MAX_MESSAGE_BYTES) -> Any:
    """The object encoded in `data`; WAMProtocolError for an oversize, malformed or refused message."""
    msgpack = require("msgpack", "wam")
    if not isinstance(data, bytes | bytearray | memoryview):
        raise WAMProtocolError(f"unpack: expected a binary message, got {type(data).__name__}")
    if len(data) > max_bytes:
        raise WAMProtocolError(f"unpack: message of {len(data)} bytes is over the limit of {max_bytes} bytes")
    try:
        return msgpack.unpackb(bytes(data), object_hook=_decode, raw=False)
    except WAMProtocolError:
        raise
    except (ValueError, TypeError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError) as exc:
        raise WAMProtocolError(f"unpack: not a valid msgpack message ({type(exc).__name__}: {exc})") from None
