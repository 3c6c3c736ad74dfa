"""The codec's hot paths against the canonical ones: piece-wise encoders (cached heads, bin 8/16/32 headers),
the byte-level finiteness test, and the subscriber's two-part receive."""
import msgpack
import numpy as np
import pytest
import zmq
from hypothesis import given, settings
from hypothesis import strategies as st

from actseg.client.subscriber import recv_parts
from actseg.protocol import INGEST, PUBLISH, Frames, ProtocolError, Update, decode, encode
from actseg.protocol import codec

pytestmark = pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")


@pytest.mark.parametrize("n,L,dtype", [(1, 31, np.float64), (1, 32, np.float64), (15, 512, np.float64),
                                       (128, 512, np.float32), (16, 512, np.float64), (20, 512, np.float64),
                                       (4096, 64, np.float32), (3, 1, np.float32), (200, 1, np.float64)])
def test_frames_encoder_at_bin_header_edges(n, L, dtype):
    # x bytes 248/256 (bin 8 -> 16), 61440/65536 (16 -> 32), 80 kB, 256 kB, 1 MiB (bin 32); ts 1600 B (bin 16)
    rng = np.random.default_rng(n * L)
    x, ts = rng.normal(size=(n, L)).astype(dtype), np.cumsum(rng.random(n))
    for counter in (0, 127, 128, 255, 256, 65535, 65536, 2**32, 2**63 - n):
        data = codec.encode_frames("rig-" + str(L), counter, ts, x)
        assert data == encode(Frames("rig-" + str(L), counter, ts, x))
        back = decode(data, INGEST)
        assert back.counter == counter and back.x.dtype == dtype and back.x.tobytes() == x.tobytes()


def test_bin_header_is_msgpacks():
    for size in (0, 1, 255, 256, 65535, 65536, 2**20):
        blob = bytes(size)
        assert codec._bin_header(size) + blob == msgpack.packb(blob, use_bin_type=True)


@pytest.mark.parametrize("n,lag,all_lags", [(1, 30, False), (1, 0, False), (64, 30, True), (3, 1024, True),
                                            (4096, 7, False), (2, 200, False)])
def test_update_encoder_equals_canonical(n, lag, all_lags):
    rng = np.random.default_rng(lag)
    p = rng.random((n, lag + 1) if all_lags else n)
    ts = rng.random(n)
    ts[0] = np.nan
    for stream, seq, frame in [("s", 0, 0), ("a" * 64, 2**40, 2**63 - 1), ("s", 70000, 128)]:
        data = codec.encode_update(stream, 1, seq, frame, lag, p, ts)
        assert data == encode(Update(stream, 1, seq, frame, lag, p, ts))
        back = decode(data, PUBLISH)
        assert back.p.shape == p.shape and back.p.tobytes() == p.tobytes() and back.seq == seq


def test_piece_caches_stay_bounded_and_correct_after_clearing():
    x, ts = np.zeros((1, 2)), np.zeros(1)
    for i in range(codec._CACHE_MAX + 10):
        assert codec.encode_frames(f"s{i}", i, ts, x) == encode(Frames(f"s{i}", i, ts, x))
    assert len(codec._frames_heads) <= codec._CACHE_MAX
    for i in range(codec._CACHE_MAX + 10):
        codec._stream_ok(f"q{i}")
    assert len(codec._valid_streams) <= 4096


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.sampled_from([np.float64, np.float32]),
       st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                          st.sampled_from([1e308, -1.7e308, 3e38, 2.0**1023, 2.0**127, 2.0**128, 0.0, -0.0])),
                min_size=1, max_size=40))
def test_byte_level_finiteness_is_exact_or_defers(dtype, values):
    with np.errstate(over="ignore", invalid="ignore"):
        flat = np.array(values).astype(dtype)
    data = flat.tobytes()
    with np.errstate(over="ignore", invalid="ignore"):
        verdict = codec._finite(data, flat.itemsize, flat)
    if verdict:
        assert np.isfinite(flat).all()
    elif np.isfinite(flat).all():
        # "not finite" for finite values only when the sum of squares overflows (the generic path decides then)
        with np.errstate(over="ignore"):
            assert not np.isfinite(flat.dot(flat))


def test_fast_decode_accepts_huge_finite_values_and_refuses_inf():
    for big in (1e308, -1.5e308, 2.0**1023):
        msg = decode(codec.encode_frames("s", 0, np.zeros(1), np.array([[big, 1.0]])), INGEST)
        assert msg.x[0, 0] == big
    inf_frame = codec.encode_frames("s", 0, np.zeros(1), np.array([[np.inf, 1.0]]))
    with pytest.raises(ProtocolError):
        decode(inf_frame, INGEST)


def test_recv_parts_equals_recv_multipart():
    ctx = zmq.Context()
    a, b = ctx.socket(zmq.PAIR), ctx.socket(zmq.PAIR)
    a.bind("inproc://parts")
    b.connect("inproc://parts")
    try:
        sent = [[b"only"], [b"topic", b"payload"], [b"t", b"", b"3", b"four"], [b"", b""]]
        for parts in sent:
            a.send_multipart(parts)
        got = [recv_parts(b) for _ in sent]
        assert got == sent
        with pytest.raises(zmq.Again):
            recv_parts(b, zmq.NOBLOCK)
    finally:
        a.close(linger=0)
        b.close(linger=0)
        ctx.term()


@pytest.mark.parametrize("stream", ["s", "rig-10", "x" * 64])
def test_ack_encoder_equals_canonical(stream):
    from actseg.protocol import REPLY, Ack
    for counter in (0, 1, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 2**63 - 2, 2**63 - 1):
        for durable in (False, True):
            data = codec.encode_ack(stream, counter, durable)
            assert data == encode(Ack(stream, counter, durable))
            back = decode(data, REPLY)
            assert (back.stream, back.counter, back.durable) == (stream, counter, durable)
