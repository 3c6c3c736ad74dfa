"""Hostile and broken input against a real `actseg serve` process, one test per kind of bad input.

Each case runs while an honest rig streams to the same daemon: the bad message is injected in the middle of that
stream. Every case checks (1) the clear error the sender gets (where a sender can be answered: the decoder's own
verdict on the same bytes, or the stream state's refusal), (2) the metric that counts it (scraped from
/metrics), (3) a log line naming it, (4) that the daemon keeps running, and (5) that the honest stream's
published messages are bit for bit those of an undisturbed run (seq, frames, probabilities, timestamps, events).
"""
import time

import msgpack
import numpy as np
import pytest
import zmq

from actseg.client.rig import RigPublisher
from actseg.client.subscriber import Subscriber
from actseg.protocol import (INGEST, REPLY, Ack, Close, ErrorCode, ErrorMessage, Frames, Heartbeat, Open, Opened,
                             ProtocolError, StreamClosed, StreamProfile, decode, encode)
from actseg.protocol.codec import encode_frames
from actseg.service import GaussWishartPoly, OnlineSegmenter
from tests.helpers import motion

DIMS, LAG, DT, R = 3, 6, 1 / 120, 32
T, INJECT_AT = 150, 75
MAX_BYTES = 64 * 1024          # tightened [limits] max_message_bytes: ZMQ_MAXMSGSIZE on the ingest socket
CONFIG = {"model": {"order": 3, "noise_sd": 0.05, "coef_var": 160.0, "hazard": 1 / 120, "lag": 30, "analysis_fps": 0.0}, "limits": {"max_message_bytes": MAX_BYTES, "stream_idle_timeout": 0.0, "max_gap_frames": 100,
                     "max_streams": 64},
          "heartbeat": {"interval": 0.1}}
DAEMON = {"config": CONFIG}     # the conftest's daemon fixture


X_GOOD = motion(T, seed=11, pieces=3)


def fingerprint(msgs):
    """What a subscriber saw, without the stream name and incarnation (each case opens a stream of its own)."""
    out = []
    for m in msgs:
        d = {f.name: getattr(m, f.name) for f in m.FIELDS if f.name not in ("stream", "id", "incarnation")}
        out.append((m.TYPE, tuple((k, v.tobytes() if isinstance(v, np.ndarray) else v) for k, v in d.items())))
    return out


def honest_run(daemon, name, inject=None):
    """Stream X_GOOD as `name` in batches of 5, calling inject() half way; return what a subscriber saw."""
    with Subscriber(daemon.publish, [name], report_gaps=True) as sub, RigPublisher(daemon.ingest) as rig:
        assert sub.wait_ready(10)
        rig.open(name, DIMS, DT, lag=LAG, max_hypotheses=R)
        for i in range(0, T, 5):
            if i == INJECT_AT and inject is not None:
                inject()
            rig.send_batch(name, X_GOOD[i:i + 5], np.arange(i, i + 5) * DT)
        rig.close_stream(name)
        msgs, deadline = [], time.monotonic() + 10
        while time.monotonic() < deadline:
            m = sub.recv(timeout=0.5)
            if m is not None:
                msgs.append(m)
                if isinstance(m, StreamClosed):
                    break
        assert msgs and isinstance(msgs[-1], StreamClosed), "the honest stream did not finish"
        assert not sub.gaps
    return msgs


@pytest.fixture(scope="module")
def undisturbed(daemon):
    msgs = honest_run(daemon, "baseline")
    Q = OnlineSegmenter(GaussWishartPoly(dims=DIMS, order=3, dt=DT), hazard=1 / 120, lag=LAG,
                        max_hypotheses=R).run(X_GOOD)
    got = np.concatenate([m.p for m in msgs if m.TYPE == "update"])
    assert np.array_equal(got, Q[:, LAG])                 # the baseline itself is the engine's numbers
    return fingerprint(msgs)


class Peer:
    """A raw DEALER: sends arbitrary bytes, reads replies."""

    def __init__(self, ctx, endpoint):
        self.sock = ctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.connect(endpoint)

    def send(self, payload):
        if isinstance(payload, list):
            self.sock.send_multipart(payload)
        else:
            self.sock.send(payload)

    def reply(self, timeout=5.0):
        assert self.sock.poll(int(timeout * 1000)), "no reply from the daemon"
        return decode(self.sock.recv(), REPLY)

    def replies(self, wait=0.3):
        out, deadline = [], time.monotonic() + wait
        while self.sock.poll(max(1, int((deadline - time.monotonic()) * 1000))):
            out.append(decode(self.sock.recv(), REPLY))
        return out

    def open(self, stream, first_counter=0):
        self.send(encode(Open(stream, DIMS, DT, lag=LAG, max_hypotheses=R, first_counter=first_counter)))
        assert isinstance(self.reply(), Opened)

    def frames(self, stream, counter, n, ts0=None, dims=DIMS):
        ts = np.arange(counter, counter + n) * DT if ts0 is None else ts0 + np.arange(n) * DT
        self.send(encode_frames(stream, counter, ts, np.zeros((n, dims)) + 0.1))

    def error_for(self, code, timeout=5.0):
        """The first `error` reply with this code (acks on the way are skipped)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.reply(timeout=max(0.01, deadline - time.monotonic()))
            if isinstance(msg, ErrorMessage) and msg.code == code:
                return msg
            assert isinstance(msg, (Ack, Opened, StreamProfile)) or msg.code == ErrorCode.DUPLICATE_FRAMES, msg
        raise AssertionError(f"no {code!r} error")

    def close(self):
        self.sock.close()


def local_verdict(payload):
    try:
        decode(payload, INGEST)
    except ProtocolError as exc:
        return exc.code
    raise AssertionError("the test payload decodes")


def frames_map(**over):
    ts = np.arange(2) * DT
    obj = {"v": 1, "type": "frames", "stream": "nobody", "counter": 0,
           "ts": {"dtype": "<f8", "shape": [2], "data": ts.tobytes()},
           "x": {"dtype": "<f8", "shape": [2, DIMS], "data": np.zeros((2, DIMS)).tobytes()}}
    obj.update(over)
    return msgpack.packb(obj, use_bin_type=True)


_GOOD_FRAMES = encode(Frames("nobody", 0, np.arange(4) * DT, np.zeros((4, DIMS))))
_rng = np.random.default_rng(5)

# (name, payload, expected code, what the sender can tell: the ref_type it gets back)
DECODE_CASES = [
    ("truncated", _GOOD_FRAMES[:-7], ErrorCode.MALFORMED, None),
    ("random_bytes", b"\xc1" + _rng.bytes(300), ErrorCode.MALFORMED, None),
    ("trailing_bytes", _GOOD_FRAMES + b"\x00", ErrorCode.MALFORMED, None),
    ("not_a_map", msgpack.packb([1, "frames", {"stream": "s"}]), ErrorCode.NOT_A_MAP, None),
    ("no_version", msgpack.packb({"type": "close", "stream": "s"}), ErrorCode.UNSUPPORTED_VERSION, "close"),
    ("version_2", msgpack.packb({"v": 2, "type": "close", "stream": "s"}), ErrorCode.UNSUPPORTED_VERSION, "close"),
    ("unknown_type", msgpack.packb({"v": 1, "type": "teleport", "stream": "s"}), ErrorCode.UNKNOWN_TYPE,
     "teleport"),
    ("publish_type_on_ingest", msgpack.packb({"v": 1, "type": "update", "stream": "s"}), ErrorCode.UNKNOWN_TYPE,
     "update"),
    ("missing_field", msgpack.packb({"v": 1, "type": "close"}), ErrorCode.MISSING_FIELD, "close"),
    ("unknown_field", msgpack.packb({"v": 1, "type": "close", "stream": "s", "sudo": True}),
     ErrorCode.UNKNOWN_FIELD, "close"),
    ("counter_is_string", frames_map(counter="7"), ErrorCode.WRONG_TYPE, "frames"),
    ("counter_is_bool", frames_map(counter=True), ErrorCode.WRONG_TYPE, "frames"),
    ("dims_is_float", msgpack.packb({"v": 1, "type": "open", "stream": "s", "dims": 3.0, "dt": 0.01}),
     ErrorCode.WRONG_TYPE, "open"),
    ("stream_is_bytes", msgpack.packb({"v": 1, "type": "close", "stream": b"s"}, use_bin_type=True),
     ErrorCode.WRONG_TYPE, "close"),
    ("ext_type", msgpack.packb({"v": 1, "type": "close", "stream": msgpack.ExtType(5, b"xx")}),
     ErrorCode.WRONG_TYPE, None),     # ext types fail the whole unpacking: nothing to point at
    ("stream_id_too_long", msgpack.packb({"v": 1, "type": "close", "stream": "s" * 65}),
     ErrorCode.LIMIT_EXCEEDED, "close"),
    ("channel_name_too_long", msgpack.packb({"v": 1, "type": "open", "stream": "s", "dims": 1, "dt": 0.01,
                                             "channels": ["c" * 65]}), ErrorCode.LIMIT_EXCEEDED, "open"),
    ("batch_too_long", frames_map(ts={"dtype": "<f8", "shape": [4097], "data": np.zeros(4097).tobytes()},
                                  x={"dtype": "<f4", "shape": [4097, 1], "data": np.zeros(4097, "<f4").tobytes()}),
     ErrorCode.LIMIT_EXCEEDED, "frames"),
    ("dims_out_of_range", msgpack.packb({"v": 1, "type": "open", "stream": "s", "dims": 513, "dt": 0.01}),
     ErrorCode.OUT_OF_RANGE, "open"),
    ("array_bytes_short", frames_map(x={"dtype": "<f8", "shape": [2, DIMS], "data": b"\x00" * 40}),
     ErrorCode.BAD_ARRAY, "frames"),
    ("array_dtype_int", frames_map(x={"dtype": "<i8", "shape": [2, DIMS], "data": b"\x00" * 48}),
     ErrorCode.BAD_ARRAY, "frames"),
    ("infinite_value", frames_map(x={"dtype": "<f8", "shape": [2, DIMS],
                                     "data": np.array([0, 0, np.inf, 0, 0, 0.]).tobytes()}),
     ErrorCode.BAD_VALUE, "frames"),
    ("timestamps_count_mismatch", frames_map(ts={"dtype": "<f8", "shape": [1], "data": np.zeros(1).tobytes()}),
     ErrorCode.BAD_ARRAY, "frames"),
]


def counter_value(daemon, name, labels=""):
    return daemon.metric(name, labels)


def new_log_records(daemon, since):
    return daemon.logs()[since:]


@pytest.mark.parametrize("name,payload,code,ref_type", DECODE_CASES, ids=[c[0] for c in DECODE_CASES])
def test_undecodable_message(daemon, undisturbed, name, payload, code, ref_type):
    assert local_verdict(payload) == code, "the test's payload is not the case it claims to be"
    ctx = zmq.Context()
    peer = Peer(ctx, daemon.ingest)
    before = counter_value(daemon, "actseg_decode_errors_total", f'code="{code.name}"')
    sent_before = counter_value(daemon, "actseg_errors_sent_total", f'code="{code.name}"')
    log_mark = len(daemon.lines)
    got = {}

    def inject():
        peer.send(payload)
        got["reply"] = peer.reply()

    try:
        msgs = honest_run(daemon, f"good-{name}", inject)
    finally:
        peer.close()
        ctx.term()
    err = got["reply"]
    assert isinstance(err, ErrorMessage) and err.code == code, err
    assert err.ref_type == ref_type and err.message
    assert fingerprint(msgs) == undisturbed
    assert counter_value(daemon, "actseg_decode_errors_total", f'code="{code.name}"') == before + 1
    assert counter_value(daemon, "actseg_errors_sent_total", f'code="{code.name}"') == sent_before + 1
    assert any(r.get("code") == code.name and r["level"] == "warning" for r in new_log_records(daemon, log_mark))


def _setup_victim(peer, stream, n=10, first_counter=0):
    peer.open(stream, first_counter)
    peer.frames(stream, first_counter, n)
    peer.send(encode(Heartbeat(stream)))          # asks for an ack: the frames are processed
    while True:
        msg = peer.reply()
        if isinstance(msg, Ack) and msg.counter == first_counter + n - 1:
            return


def _wrong_width(peer, s):
    _setup_victim(peer, s)
    peer.frames(s, 10, 3, dims=DIMS + 1)


def _never_opened(peer, s):
    peer.frames(s, 0, 3)


def _duplicate(peer, s):
    _setup_victim(peer, s)
    peer.frames(s, 5, 5)                    # counters 5..9 were processed already


def _out_of_order(peer, s):
    _setup_victim(peer, s)
    peer.frames(s, 20, 2)                   # 10..19 are filled in as missing frames
    peer.frames(s, 12, 2)                   # then 12, 13 arrive: too late


def _backwards(peer, s):
    _setup_victim(peer, s)
    peer.frames(s, 10, 2, ts0=0.0)          # timestamps 0.0 after the first ten frames' 0.075


def _gap_too_large(peer, s):
    _setup_victim(peer, s)
    peer.frames(s, 10 + 101, 2)             # max_gap_frames = 100


def _before_first_counter(peer, s):
    _setup_victim(peer, s, first_counter=1000)
    peer.frames(s, 500, 2)


def _close_unknown(peer, s):
    peer.send(encode(Close(s)))


def _heartbeat_unknown(peer, s):
    peer.send(encode(Heartbeat(s)))


def _open_different_settings(peer, s):
    peer.open(s)
    peer.send(encode(Open(s, DIMS, DT, lag=LAG + 1, max_hypotheses=R)))


def _multipart(peer, s):
    peer.send([b"extra", encode(Close(s))])


# (name, action, expected code, metric name, metric labels, frames refused)
STATE_CASES = [
    ("wrong_number_of_values", _wrong_width, ErrorCode.DIMS_MISMATCH, "actseg_frames_dropped_total",
     'reason="dims_mismatch"', 3),
    ("stream_never_opened", _never_opened, ErrorCode.UNKNOWN_STREAM, "actseg_frames_dropped_total",
     'reason="unknown_stream"', 3),
    ("duplicate_counters", _duplicate, ErrorCode.DUPLICATE_FRAMES, "actseg_frames_dropped_total",
     'reason="duplicate"', 5),
    ("out_of_order_counters", _out_of_order, ErrorCode.LATE_FRAMES, "actseg_frames_dropped_total",
     'reason="late"', 2),
    ("timestamps_backwards", _backwards, ErrorCode.TIMESTAMPS_BACKWARDS, "actseg_frames_dropped_total",
     'reason="timestamps_backwards"', 2),
    ("gap_too_large", _gap_too_large, ErrorCode.GAP_TOO_LARGE, "actseg_frames_dropped_total",
     'reason="gap_too_large"', 2),
    ("counter_before_first_counter", _before_first_counter, ErrorCode.BAD_COUNTER, "actseg_frames_dropped_total",
     'reason="bad_counter"', 2),
    ("close_unknown_stream", _close_unknown, ErrorCode.UNKNOWN_STREAM, None, None, 0),
    ("heartbeat_unknown_stream", _heartbeat_unknown, ErrorCode.UNKNOWN_STREAM, None, None, 0),
    ("open_with_different_settings", _open_different_settings, ErrorCode.STREAM_EXISTS, None, None, 0),
    ("multipart_message", _multipart, ErrorCode.MALFORMED, "actseg_decode_errors_total", 'code="MALFORMED"', 0),
]


@pytest.mark.parametrize("name,action,code,metric,labels,refused", STATE_CASES, ids=[c[0] for c in STATE_CASES])
def test_message_the_stream_state_refuses(daemon, undisturbed, name, action, code, metric, labels, refused):
    ctx = zmq.Context()
    peer = Peer(ctx, daemon.ingest)
    victim = f"victim-{name}".replace("_", "-")
    before = counter_value(daemon, metric, labels) if metric else 0.0
    sent_before = counter_value(daemon, "actseg_errors_sent_total", f'code="{code.name}"')
    log_mark = len(daemon.lines)
    got = {}

    def inject():
        action(peer, victim)
        got["error"] = peer.error_for(code)

    try:
        msgs = honest_run(daemon, f"good-{name}".replace("_", "-"), inject)
        counts = (counter_value(daemon, metric, labels) if metric else 0.0,
                  counter_value(daemon, "actseg_errors_sent_total", f'code="{code.name}"'))
        peer.send(encode(Close(victim)))           # tidy up (an unknown stream's close is refused: fine)
        peer.replies()
    finally:
        peer.close()
        ctx.term()
    err = got["error"]
    assert err.message and (err.stream == victim or code == ErrorCode.MALFORMED)
    assert fingerprint(msgs) == undisturbed
    if metric:
        assert counts[0] == before + max(refused, 1)
    assert counts[1] == sent_before + 1
    records = new_log_records(daemon, log_mark)
    assert any(r.get("code") == code.name for r in records), [r for r in records if r["level"] != "info"][-5:]


def test_oversize_message_is_cut_off_by_libzmq_counted_and_the_sender_can_go_on(daemon, undisturbed):
    """Beyond ZMQ_MAXMSGSIZE libzmq drops the connection before buffering the message: there is nobody to
    answer; the socket monitor sees the disconnect and the daemon counts it. The DEALER reconnects by itself and
    its next (valid) message is served."""
    ctx = zmq.Context()
    peer = Peer(ctx, daemon.ingest)
    labels = 'cause="too_large",socket="ingest"'
    before = counter_value(daemon, "actseg_disconnects_total", labels)
    log_mark = len(daemon.lines)
    got = {}
    big = encode(Frames("nobody", 0, np.arange(4000) * DT, np.zeros((4000, 3))))
    assert len(big) > MAX_BYTES

    def inject():
        peer.send(encode(Heartbeat("nobody")))
        assert peer.reply().code == ErrorCode.UNKNOWN_STREAM          # connected and served
        peer.send(big)
        deadline = time.monotonic() + 5
        while counter_value(daemon, "actseg_disconnects_total", labels) < before + 1:
            assert time.monotonic() < deadline, "the oversize disconnect was not counted"
            time.sleep(0.05)
        assert not peer.replies(wait=0.2)                              # no answer to the cut-off message
        peer.send(encode(Close("nobody")))                             # the same socket, reconnected
        got["after"] = peer.reply()

    try:
        msgs = honest_run(daemon, "good-oversize", inject)
    finally:
        peer.close()
        ctx.term()
    assert got["after"].code == ErrorCode.UNKNOWN_STREAM
    assert fingerprint(msgs) == undisturbed
    assert counter_value(daemon, "actseg_disconnects_total", labels) == before + 1
    assert any(r.get("cause") == "too_large" for r in new_log_records(daemon, log_mark))
    assert daemon.proc.poll() is None


def test_daemon_survived_every_case(daemon):
    from actseg.client.control import ControlClient
    with ControlClient(daemon.control) as ctl:
        status = ctl.status()
    assert status.errors > 0 and daemon.proc.poll() is None
