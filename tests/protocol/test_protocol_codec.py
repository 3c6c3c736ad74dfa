"""Codec behaviour beyond the golden vectors: canonical form, limits at their edges, direction filtering."""
import math

import msgpack
import numpy as np
import pytest

from actseg.protocol import (CONTROL, INGEST, PUBLISH, ErrorCode, Frames, Open, ProtocolError, Update, decode,
                             encode, limits)
from actseg.protocol.codec import encode_frames


def raw(**fields):
    return msgpack.packb({"v": 1, **fields}, use_bin_type=True)


def arr(dtype, shape, values):
    return {"dtype": dtype, "shape": shape, "data": np.asarray(values, dtype=dtype).tobytes()}


def code_of(data, allowed=None):
    with pytest.raises(ProtocolError) as info:
        decode(data) if allowed is None else decode(data, allowed)
    return info.value.code


def test_frames_roundtrip_keeps_values_dtype_and_nan():
    x = np.array([[0.5, np.nan], [1e-300, -3.25]], dtype=np.float32)
    msg = decode(encode(Frames("s", 41, np.array([1.0, 1.5]), x)))
    assert msg.counter == 41 and msg.x.dtype == np.float32
    np.testing.assert_array_equal(msg.x, x)
    np.testing.assert_array_equal(msg.ts, [1.0, 1.5])


def test_fast_encoder_equals_canonical_encoder():
    rng = np.random.default_rng(0)
    for n, L, dt in [(1, 1, np.float64), (7, 30, np.float64), (3, 512, np.float32)]:
        x, ts = rng.normal(size=(n, L)).astype(dt), np.cumsum(rng.random(n))
        assert encode_frames("rig", 9, ts, x) == encode(Frames("rig", 9, ts, x))


def test_key_order_does_not_matter_on_decode_but_encode_is_canonical():
    fields = {"type": "close", "stream": "a"}
    reordered = msgpack.packb({"stream": "a", "type": "close", "v": 1})
    assert decode(reordered).stream == "a"
    assert encode(decode(reordered)) == raw(**fields)


def test_integer_encoded_floats_are_accepted():
    msg = decode(raw(type="open", stream="a", dims=2, dt=1, coef_var=160))
    assert msg.dt == 1.0 and type(msg.dt) is float and msg.coef_var == 160.0


@pytest.mark.parametrize("stream,ok", [("a", True), ("A-z_0.9", True), ("r" * 64, True), ("r" * 65, False),
                                       ("", False), ("a b", False), ("a/b", False), ("é", False),
                                       ("$daemon", False), ("a:b", False)])
def test_stream_id_charset_and_length(stream, ok):
    data = raw(type="close", stream=stream)
    if ok:
        assert decode(data).stream == stream
    else:
        assert code_of(data) in (ErrorCode.OUT_OF_RANGE, ErrorCode.LIMIT_EXCEEDED)


def test_dims_limit_edges():
    assert decode(raw(type="open", stream="a", dims=512, dt=0.01)).dims == 512
    assert code_of(raw(type="open", stream="a", dims=0, dt=0.01)) == ErrorCode.OUT_OF_RANGE
    assert code_of(raw(type="open", stream="a", dims=513, dt=0.01)) == ErrorCode.OUT_OF_RANGE


def test_batch_limits():
    n = limits.MAX_BATCH_FRAMES
    ok = raw(type="frames", stream="a", counter=0, ts=arr("<f8", [n], np.arange(n)), x=arr("<f8", [n, 1], np.zeros((n, 1))))
    assert decode(ok).x.shape == (n, 1)
    n += 1
    big = raw(type="frames", stream="a", counter=0, ts=arr("<f8", [n], np.arange(n)), x=arr("<f8", [n, 1], np.zeros((n, 1))))
    assert code_of(big) == ErrorCode.LIMIT_EXCEEDED
    rows = limits.MAX_BATCH_VALUES // 512 + 1
    too_many = raw(type="frames", stream="a", counter=0, ts=arr("<f8", [rows], np.arange(rows)),
                   x=arr("<f4", [rows, 512], np.zeros((rows, 512))))
    assert code_of(too_many) == ErrorCode.LIMIT_EXCEEDED


def test_zero_frames_is_refused():
    data = raw(type="frames", stream="a", counter=0, ts=arr("<f8", [0], []), x=arr("<f8", [0, 3], np.zeros((0, 3))))
    assert code_of(data) == ErrorCode.BAD_ARRAY


def test_whole_message_size_limit():
    assert code_of(b"\x00" * (limits.MAX_MESSAGE_BYTES + 1)) == ErrorCode.TOO_LARGE


def test_nan_frames_are_data_but_inf_is_not():
    nan_frame = raw(type="frames", stream="a", counter=0, ts=arr("<f8", [1], [0.0]), x=arr("<f8", [1, 2], [[np.nan, 1]]))
    assert math.isnan(decode(nan_frame).x[0, 0])
    inf_frame = raw(type="frames", stream="a", counter=0, ts=arr("<f8", [1], [0.0]), x=arr("<f8", [1, 2], [[-np.inf, 1]]))
    assert code_of(inf_frame) == ErrorCode.BAD_VALUE


def test_counter_overflow_across_the_batch():
    data = raw(type="frames", stream="a", counter=limits.MAX_COUNTER, ts=arr("<f8", [2], [0, 1]),
               x=arr("<f8", [2, 1], [[0], [1]]))
    assert code_of(data) == ErrorCode.OUT_OF_RANGE
    assert code_of(raw(type="frames", stream="a", counter=2**64 - 1, ts=arr("<f8", [1], [0]),
                       x=arr("<f8", [1, 1], [[0]]))) == ErrorCode.OUT_OF_RANGE


def test_direction_filter():
    data = encode(Update("a", 1, 0, 0, 2, np.array([0.5]), np.array([0.0])))
    assert decode(data, PUBLISH).TYPE == "update"
    assert code_of(data, INGEST) == ErrorCode.UNKNOWN_TYPE
    assert code_of(raw(type="status"), INGEST) == ErrorCode.UNKNOWN_TYPE
    assert decode(raw(type="status"), CONTROL).TYPE == "status"


def test_settings_cross_checks():
    assert code_of(raw(type="open", stream="a", dims=3, dt=0.01, nu=2.0)) == ErrorCode.OUT_OF_RANGE
    assert code_of(raw(type="open", stream="a", dims=2, dt=0.01, channels=["x", "x"])) == ErrorCode.OUT_OF_RANGE
    assert code_of(raw(type="open", stream="a", dims=2, dt=0.01,
                       noise_sd=arr("<f8", [3], [1, 1, 1]))) == ErrorCode.BAD_ARRAY
    assert code_of(raw(type="open", stream="a", dims=2, dt=0.01,
                       noise_sd=arr("<f8", [2], [1, 0]))) == ErrorCode.OUT_OF_RANGE
    assert code_of(raw(type="open", stream="a", dims=2, dt=0.01, channels=["a\n", "b"])) == ErrorCode.OUT_OF_RANGE
    assert code_of(raw(type="open", stream="a", dims=2, dt=0.01, profile="Fast!")) == ErrorCode.OUT_OF_RANGE


def test_update_shapes():
    ok = Update("a", 1, 0, 0, 2, np.zeros((4, 3)), np.zeros(4))
    assert decode(encode(ok)).p.shape == (4, 3)
    with pytest.raises(ProtocolError):
        encode(Update("a", 1, 0, 0, 2, np.zeros((4, 2)), np.zeros(4)))
    with pytest.raises(ProtocolError):
        encode(Update("a", 1, 0, 0, 2, np.zeros(4), np.zeros(3)))


def test_encode_refuses_what_decode_would_refuse():
    with pytest.raises(ProtocolError):
        encode(Open("bad id", dims=3, dt=0.01))
    with pytest.raises(ProtocolError):
        encode(Frames("a", 0, np.array([np.inf]), np.zeros((1, 2))))


def test_error_message_to_exception():
    from actseg.protocol import ErrorMessage
    exc = ErrorMessage(202, "wrong dims", "frames", "a", 7).to_exception()
    assert exc.code == ErrorCode.DIMS_MISMATCH and exc.counter == 7 and "wrong dims" in str(exc)


def test_fast_update_encoder_equals_canonical_encoder():
    from actseg.protocol.codec import encode_update
    for p in (np.array([0.5]), np.linspace(0, 1, 12).reshape(3, 4)):
        ts = np.array([1.0, np.nan, 2.0])[:p.shape[0]]
        assert encode_update("s", 1, 1, 2, 3, p, ts) == encode(Update("s", 1, 1, 2, 3, p, ts))
