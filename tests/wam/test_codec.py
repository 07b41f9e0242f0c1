"""The msgpack-numpy codec against openpi-client's own: same bytes both ways, refused dtypes, bounded size."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from openpi_client import msgpack_numpy

from harnesswam.errors import WAMProtocolError
from harnesswam.wam import codec

MESSAGE = {
    "observation/image": np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3),
    "observation/state": np.linspace(-1, 1, 8),
    "prompt": "pick up the red cube",
    "nested": {"ints": np.array([[1, 2]], dtype=np.int32), "scalar": np.float32(2.5), "list": [1, "a", None]},
}


def _equal(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray | np.generic):
        return a.dtype == b.dtype and np.shape(a) == np.shape(b) and np.array_equal(a, b)
    return a == b


def test_encoding_is_the_same_as_openpi_client_both_ways() -> None:
    assert codec.pack(MESSAGE) == msgpack_numpy.packb(MESSAGE)
    assert _equal(codec.unpack(msgpack_numpy.packb(MESSAGE)), MESSAGE)
    assert _equal(msgpack_numpy.unpackb(codec.pack(MESSAGE)), MESSAGE)


@pytest.mark.parametrize("dtype", [object, np.complex128, np.dtype([("a", "<i4")])])
def test_object_void_and_complex_arrays_are_refused_when_packing(dtype) -> None:
    with pytest.raises(WAMProtocolError, match="not allowed"):
        codec.pack({"x": np.zeros(2, dtype=dtype)})


@pytest.mark.parametrize("dtype", ["|O", "<c16", "|V8"])
def test_object_void_and_complex_arrays_are_refused_when_unpacking(dtype: str) -> None:
    raw = msgpack.packb({"x": {b"__ndarray__": True, b"data": b"\0" * 16, b"dtype": dtype, b"shape": [1]}})
    with pytest.raises(WAMProtocolError, match="not allowed"):
        codec.unpack(raw)


def test_an_array_whose_data_does_not_fit_its_shape_is_refused() -> None:
    raw = msgpack.packb({b"__ndarray__": True, b"data": b"\0" * 7, b"dtype": "<f8", b"shape": [2]})
    with pytest.raises(WAMProtocolError, match="needs 16 bytes, got 7"):
        codec.unpack(raw)


def test_oversize_and_garbage_messages_are_protocol_errors() -> None:
    big = codec.pack({"x": np.zeros(1000)})
    with pytest.raises(WAMProtocolError, match="over the limit of 100 bytes"):
        codec.unpack(big, max_bytes=100)
    with pytest.raises(WAMProtocolError, match="not a valid msgpack"):
        codec.unpack(b"\xc1\xc1 not msgpack")
    with pytest.raises(WAMProtocolError, match="binary message"):
        codec.unpack("text")  # type: ignore[arg-type]


def test_decoded_arrays_are_read_only_views() -> None:
    out = codec.unpack(codec.pack({"x": np.ones(3)}))["x"]
    assert not out.flags.writeable
