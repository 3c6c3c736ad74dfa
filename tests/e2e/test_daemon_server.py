"""`actseg serve` as a real process on loopback: numbers, errors, isolation, control, metrics, logs, shutdown."""
import json
import os
import socket
import time

import msgpack
import numpy as np
import pytest
import zmq

from actseg.client.control import ControlClient
from actseg.client.daemon_process import DaemonProcess
from actseg.client.errors import DaemonError
from actseg.client.rig import RigPublisher
from actseg.client.subscriber import Subscriber
from actseg.protocol import (REPLY, Boundary, ErrorCode, ErrorMessage, ProtocolError, StreamClosed, StreamOpened,
                             Update, decode)
from actseg.service import GaussWishartPoly, OnlineSegmenter
from tests.helpers import motion

DIMS, LAG, DT, R = 3, 6, 1 / 120, 32
CONFIG = {"model": {"order": 3, "noise_sd": 0.05, "coef_var": 160.0, "hazard": 1 / 120, "lag": 30, "analysis_fps": 0.0}, "limits": {"max_streams": 6, "stream_idle_timeout": 2.0, "max_lag": 100}, "heartbeat": {"interval": 0.1}}
DAEMON = {"config": CONFIG}     # the conftest's daemon fixture


def reference(X):
    seg = OnlineSegmenter(GaussWishartPoly(dims=DIMS, order=3, dt=DT), hazard=1 / 120, lag=LAG, max_hypotheses=R,
                          on_nan="missing")
    return seg.run(X)[:, LAG]


def collect(sub, stream, timeout=10.0):
    """Every message of `stream` up to its stream_closed."""
    out, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = sub.recv(timeout=0.5)
        if m is not None and getattr(m, "stream", None) == stream:
            out.append(m)
            if isinstance(m, StreamClosed):
                return out
    raise AssertionError(f"no stream_closed for {stream}; got {[x.TYPE for x in out][-5:]}")


def updates(msgs):
    return np.concatenate([m.p for m in msgs if isinstance(m, Update)])


def subscribe(daemon, streams):
    sub = Subscriber(daemon.publish, streams, control=daemon.control, report_gaps=True)
    assert sub.wait_ready(10)
    return sub


def test_stream_through_the_daemon_equals_the_engine(daemon):
    X = motion(180)
    with subscribe(daemon, ["exact"]) as sub, RigPublisher(daemon.ingest) as rig:
        opened = rig.open("exact", DIMS, DT, lag=LAG, max_hypotheses=R)
        assert not opened.resumed and opened.next_counter == 0
        for i in range(60):
            rig.send("exact", X[i], ts=i * DT)
        rig.send_batch("exact", X[60:], ts=np.arange(60, 180) * DT)
        closed = rig.close_stream("exact")
        assert closed.frames == 180 and closed.next_counter == 180
        msgs = collect(sub, "exact")
    assert isinstance(msgs[0], StreamOpened) and msgs[0].lag == LAG and msgs[0].max_hypotheses == R
    assert [m.seq for m in msgs] == list(range(len(msgs))) and not sub.gaps
    assert np.array_equal(updates(msgs), reference(X))
    frames = [m.frame for m in msgs if isinstance(m, Update)]
    assert frames == list(range(60)) + [60]
    assert any(isinstance(m, Boundary) for m in msgs)


def raw_dealer(ctx, endpoint):
    s = ctx.socket(zmq.DEALER)
    s.setsockopt(zmq.LINGER, 0)
    s.connect(endpoint)
    return s


def reply(sock, timeout=5.0):
    assert sock.poll(int(timeout * 1000)), "no reply from the daemon"
    return decode(sock.recv(), REPLY)


def test_bad_input_is_answered_counted_and_changes_no_other_stream(daemon):
    X = motion(180, seed=1)
    ctx = zmq.Context()
    bad = raw_dealer(ctx, daemon.ingest)
    base = {c: daemon.metric("actseg_decode_errors_total", f'code="{c}"') for c in ("MALFORMED", "UNKNOWN_TYPE")}
    with subscribe(daemon, ["good", "victim"]) as sub, RigPublisher(daemon.ingest) as good, \
            RigPublisher(daemon.ingest) as victim:
        good.open("good", DIMS, DT, lag=LAG, max_hypotheses=R)
        victim.open("victim", DIMS, DT, lag=LAG, max_hypotheses=R)
        cases = [
            (b"\x93garbage", ErrorCode.MALFORMED),
            (msgpack.packb({"v": 2, "type": "frames"}), ErrorCode.UNSUPPORTED_VERSION),
            (msgpack.packb({"v": 1, "type": "snapshot", "stream": "good"}), ErrorCode.UNKNOWN_TYPE),
            (msgpack.packb({"v": 1, "type": "close", "stream": "x" * 100}), ErrorCode.LIMIT_EXCEEDED),
            (msgpack.packb({"v": 1, "type": "close", "stream": "never-opened"}), ErrorCode.UNKNOWN_STREAM),
        ]
        for i in range(180):
            good.send("good", X[i], ts=i * DT)
            if i == 20:
                for payload, code in cases:
                    bad.send(payload)
                    err = reply(bad)
                    assert isinstance(err, ErrorMessage) and err.code == code, (err, code)
            if i == 40:   # the victim sends frames of the wrong width, then inf: refused, other streams unaffected
                victim.send_batch("victim", np.ones((2, DIMS)), ts=[0.0, 0.01])
                victim.core.streams["victim"].dims = DIMS + 1
                victim.send("victim", np.ones(DIMS + 1), ts=0.02)
                victim.core.streams["victim"].dims = DIMS
                victim.send("victim", np.array([1.0, np.inf, 0.0]), ts=0.03)
        good.close_stream("good")
        refused = []
        for _ in range(3):
            try:
                victim.flush("victim")
                break
            except DaemonError as exc:
                refused.append((exc.code, exc.ref_type, exc.stream))
        assert set(refused) == {(ErrorCode.DIMS_MISMATCH, "frames", "victim"),
                                (ErrorCode.BAD_VALUE, "frames", "victim")}
        victim.close_stream("victim")
        msgs = collect(sub, "good")
    assert np.array_equal(updates(msgs), reference(X)), "another stream's bad input changed this stream"
    assert daemon.metric("actseg_decode_errors_total", 'code="MALFORMED"') == base["MALFORMED"] + 1
    assert daemon.metric("actseg_decode_errors_total", 'code="UNKNOWN_TYPE"') == base["UNKNOWN_TYPE"] + 1
    assert daemon.metric("actseg_frames_dropped_total", 'reason="dims_mismatch"') >= 1
    assert daemon.metric("actseg_streams_opened_total") >= 3 and daemon.metric("actseg_streams_active") == 0
    logs = daemon.logs()
    assert any(r.get("code") == "MALFORMED" and r["level"] == "warning" for r in logs)
    bad.close()
    ctx.term()


def test_frames_for_an_unknown_stream_raise_on_the_rig(daemon):
    with RigPublisher(daemon.ingest) as rig:
        rig.core.register_open("ghost", DIMS, 0)
        rig.send("ghost", np.zeros(DIMS))
        with pytest.raises(DaemonError) as info:
            rig.flush("ghost")
    assert info.value.code == ErrorCode.UNKNOWN_STREAM and info.value.stream == "ghost"


def test_open_errors_and_resume(daemon):
    with RigPublisher(daemon.ingest) as rig, RigPublisher(daemon.ingest) as other:
        with pytest.raises(ProtocolError) as info:          # refused by the client's own encoder
            rig.open("r1", DIMS, DT, lag=5000)
        assert info.value.code == ErrorCode.OUT_OF_RANGE and not isinstance(info.value, DaemonError)
        with pytest.raises(DaemonError) as info:             # within the protocol, beyond this daemon's limit
            rig.open("r1", DIMS, DT, lag=500)
        assert info.value.code == ErrorCode.LIMIT_EXCEEDED and info.value.ref_type == "open"
        with pytest.raises(DaemonError) as info:
            rig.open("r1", DIMS, DT, profile="fast")
        assert info.value.code == ErrorCode.BAD_SETTINGS and "not found" in str(info.value)
        rig.open("r1", DIMS, DT, lag=LAG, max_hypotheses=R)
        rig.send_batch("r1", motion(10), ts=np.arange(10) * DT)
        rig.flush("r1")
        again = other.open("r1", DIMS, DT, lag=LAG, max_hypotheses=R)         # same settings: resume
        assert again.resumed and again.next_counter == 10
        with pytest.raises(DaemonError) as info:
            other.open("r1", DIMS, DT, lag=LAG + 1, max_hypotheses=R)
        assert info.value.code == ErrorCode.STREAM_EXISTS
        rig.close_stream("r1")


def test_max_streams(daemon):
    rigs = [RigPublisher(daemon.ingest) for _ in range(7)]
    try:
        for i, rig in enumerate(rigs[:6]):
            rig.open(f"many{i}", DIMS, DT, max_hypotheses=4)
        with pytest.raises(DaemonError) as info:
            rigs[6].open("many6", DIMS, DT, max_hypotheses=4)
        assert info.value.code == ErrorCode.TOO_MANY_STREAMS
    finally:
        for i, rig in enumerate(rigs[:6]):
            rig.close_stream(f"many{i}")
        for rig in rigs:
            rig.close()


def test_control_and_late_joiner_catch_up(daemon):
    X = motion(180, seed=2)
    with RigPublisher(daemon.ingest) as rig, ControlClient(daemon.control) as ctl:
        rig.open("late", DIMS, DT, lag=LAG, max_hypotheses=R)
        rig.send_batch("late", X[:100], ts=np.arange(100) * DT)
        rig.flush("late")
        assert "late" in [s["stream"] for s in ctl.list_streams()]
        status = ctl.status()
        assert status.streams >= 1 and status.frames_in >= 100
        with subscribe(daemon, ["late"]) as sub:
            snap = sub.catch_up("late")
            assert snap.frame == 99 and snap.next_counter == 100
            rig.send_batch("late", X[100:], ts=np.arange(100, 180) * DT)
            rig.close_stream("late")
            msgs = collect(sub, "late")
        assert msgs[0].seq == snap.seq + 1 and not sub.gaps
        full = OnlineSegmenter(GaussWishartPoly(dims=DIMS, order=3, dt=DT), hazard=1 / 120, lag=LAG,
                               max_hypotheses=R).run(X)
        assert np.array_equal(snap.q, full[99])
        assert np.array_equal(updates(msgs), full[100:, LAG])
        with pytest.raises(DaemonError) as info:
            ctl.snapshot("late")
        assert info.value.code == ErrorCode.UNKNOWN_STREAM


def test_idle_streams_are_closed(daemon):
    with subscribe(daemon, ["idle"]) as sub, RigPublisher(daemon.ingest) as rig:
        rig.open("idle", DIMS, DT, max_hypotheses=4)
        msgs = collect(sub, "idle", timeout=8)
    assert msgs[-1].reason == "idle"


def test_metrics_and_json_logs(daemon):
    text = daemon.metrics_text()
    for name in ("actseg_frames_in_total", "actseg_frames_dropped_total", "actseg_sequence_gaps_total",
                 "actseg_decode_errors_total", "actseg_streams_active", "actseg_publish_latency_seconds_bucket"):
        assert name in text, name
    assert daemon.metric("actseg_publish_latency_seconds_count") > 0
    assert all(isinstance(r, dict) and "msg" in r for r in daemon.logs())


def test_systemd_contract_ready_watchdog_stopping_and_clean_exit(tmp_path):
    path = str(tmp_path / "notify")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as notify:
        notify.bind(path)
        notify.settimeout(10)
        d = DaemonProcess({"shutdown": {"drain_timeout": 3.0}}, metrics=False,
                          env={"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "400000"}).start()
        try:
            got = [notify.recv(256) for _ in range(3)]
            assert got[0].startswith(b"READY=1") and got[1:] == [b"WATCHDOG=1"] * 2
            with RigPublisher(d.ingest) as rig:
                rig.open("bye", DIMS, DT, max_hypotheses=4)
                rig.send_batch("bye", motion(20), ts=np.arange(20) * DT)
                rig.flush("bye")
                t0 = time.monotonic()
                assert d.stop(timeout=15) == 0
                assert time.monotonic() - t0 < 5
            seen = set()
            notify.settimeout(0.5)
            try:
                while True:
                    seen.add(notify.recv(256))
            except socket.timeout:
                pass
            assert b"STOPPING=1" in seen
        finally:
            d.kill()
    logs = d.logs()
    assert logs[-1]["msg"] == "stopped" and any(r.get("reason") == "shutdown" for r in logs)


def test_bind_failure_is_a_json_error_and_exit_1(daemon):
    port = daemon.ingest.rsplit(":", 1)[1]              # the module's daemon holds the port
    second = DaemonProcess(metrics=False, args=["--ingest", f"tcp://127.0.0.1:{port}"])
    with pytest.raises(RuntimeError):
        second.start()
    assert second.proc.wait(10) == 1
    assert all(json.loads(line) for line in second.lines if line.strip())
    assert daemon.proc.poll() is None


def test_all_lags_on_request(daemon):
    X = motion(60, seed=3)
    with subscribe(daemon, ["lags"]) as sub, RigPublisher(daemon.ingest) as rig:
        rig.open("lags", DIMS, DT, lag=LAG, max_hypotheses=R, all_lags=True)
        rig.send_batch("lags", X[:25], np.arange(25) * DT)
        rig.send_batch("lags", X[25:], np.arange(25, 60) * DT)
        rig.close_stream("lags")
        msgs = collect(sub, "lags")
    assert msgs[0].all_lags
    P = np.vstack([m.p for m in msgs if isinstance(m, Update)])
    full = OnlineSegmenter(GaussWishartPoly(dims=DIMS, order=3, dt=DT), hazard=1 / 120, lag=LAG,
                           max_hypotheses=R).run(X)
    assert P.shape == (60, LAG + 1) and np.array_equal(P, full)


def test_a_subscriber_that_stops_reading_stalls_nobody(daemon):
    """A stuck subscriber fills its own queues (the PUB high-water mark then drops for it alone); ingest and a
    reading subscriber see every message."""
    ctx = zmq.Context()
    stuck = ctx.socket(zmq.SUB)
    stuck.setsockopt(zmq.RCVHWM, 10)
    stuck.setsockopt(zmq.RCVBUF, 4096)
    stuck.setsockopt(zmq.SUBSCRIBE, b"")
    stuck.connect(daemon.publish)
    time.sleep(0.3)
    X = motion(400, seed=6)
    with subscribe(daemon, ["flood"]) as sub, RigPublisher(daemon.ingest) as rig:
        rig.open("flood", DIMS, DT, lag=LAG, max_hypotheses=4)
        for i in range(400):
            rig.send("flood", X[i], ts=i * DT)
        rig.close_stream("flood", timeout=30)
        msgs = collect(sub, "flood", timeout=30)
    assert sum(m.p.shape[0] for m in msgs if isinstance(m, Update)) == 400 and not sub.gaps
    stuck.close(linger=0)
    ctx.term()


def test_oversize_messages_are_cut_off_by_libzmq_and_visible_in_metrics():
    with DaemonProcess({"limits": {"max_message_bytes": 65536}}) as d:
        before = d.metric("actseg_ingest_connection_events_total", 'event="disconnected"')
        ctx = zmq.Context()
        big = raw_dealer(ctx, d.ingest)
        big.send(b"\x00" * 200_000)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and \
                d.metric("actseg_ingest_connection_events_total", 'event="disconnected"') <= before:
            time.sleep(0.1)
        assert d.metric("actseg_ingest_connection_events_total", 'event="disconnected"') > before
        big.close()
        ctx.term()
        with RigPublisher(d.ingest) as rig:                  # the daemon serves the next peer as usual
            rig.open("after", DIMS, DT, max_hypotheses=4)
            rig.send_batch("after", motion(10), ts=np.arange(10) * DT)
            assert rig.close_stream("after").frames == 10
