"""Issue 16 items 6 and 7: a checkpoint is bound to its stream and to a generation. A checkpoint file of another
stream put in a stream's place, or an older copy of the stream's own (a rollback behind its durable acks), is
refused at restart: the stream is not restored, the file is moved aside with a log line naming the reason, and
the rig is told CANNOT_RESUME (with the first counter after what it was acknowledged) on every message naming
the stream instead of resuming it with acknowledged frames silently lost; an open past the loss starts it
afresh. The other stream's checkpoint is never overwritten. Real daemons on 127.0.0.1, restarted on one port
set so the same RigPublisher sees the restart."""
from __future__ import annotations

import shutil
import time

import numpy as np
import pytest
import zmq

from actseg.client.daemon_process import DaemonProcess, free_port
from actseg.client.errors import DaemonError
from actseg.client.rig import RigPublisher
from actseg.protocol import ErrorCode, Heartbeat, Open, decode, encode
from actseg.protocol.messages import REPLY


def _ports():
    return {name: f"tcp://127.0.0.1:{free_port()}" for name in ("ingest", "publish", "control")}


def _daemon(state, ports):
    return DaemonProcess({**ports, "checkpoint": {"every_frames": 100, "every_seconds": 0.1}},
                         args=["--state-dir", str(state)]).start()


def _open(rig, name, dims, first_counter=0):
    return rig.open(name, dims, 0.01, order=1, noise_sd=0.1, coef_var=10.0, hazard=0.01, lag=3, max_hypotheses=4,
                    calibrate=False, first_counter=first_counter)


def _send_durable(rig, name, start, n, dims, timeout=30.0):
    rig.send_batch(name, np.random.default_rng(start).normal(size=(n, dims)), (np.arange(n) + start) * 0.01)
    rig.flush(name, timeout=timeout)
    deadline = time.monotonic() + timeout
    while rig.unacked_frames(name):
        assert time.monotonic() < deadline
        rig.heartbeat(name)
        time.sleep(0.05)


def _ask(endpoint, msg):
    """One message on a fresh DEALER; the daemon's first reply, decoded."""
    ctx = zmq.Context()
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    try:
        sock.send(encode(msg))
        assert sock.poll(10_000), "no reply"
        return decode(sock.recv(), REPLY)
    finally:
        sock.close()
        ctx.term()


def _refused(d, stream):
    return [r for r in d.logs() if r.get("msg", "").startswith("checkpoint refused") and r.get("stream") == stream]


def test_a_checkpoint_of_another_stream_is_refused_and_never_overwrites_the_other_s(tmp_path):
    state, ports = tmp_path / "state", _ports()
    first = _daemon(state, ports)
    try:
        with RigPublisher(first.ingest, timeout=30) as rig:
            _open(rig, "victim", 2)
            _open(rig, "other", 3)
            _send_durable(rig, "victim", 0, 150, 2)
            _send_durable(rig, "other", 0, 250, 3)
    finally:
        assert first.stop() == 0
    shutil.copy(state / "other.ckpt.npz", state / "victim.ckpt.npz")
    second = _daemon(state, ports)
    try:
        assert second.ready["restored_streams"] == ["other"]
        (line,) = _refused(second, "victim")
        assert "another stream" in line["reason"] and "'other'" in line["reason"]
        assert not (state / "victim.ckpt.npz").exists()
        assert any(p.name.startswith("victim.ckpt.npz.refused-") for p in state.iterdir())
        assert second.metric("actseg_checkpoints_refused_total") == 1
        reply = _ask(second.ingest, Heartbeat("victim"))
        assert reply.code == ErrorCode.CANNOT_RESUME and reply.counter == 150 and reply.stream == "victim"
        reply = _ask(second.ingest, Open("victim", 2, 0.01, order=1, noise_sd=0.1, coef_var=10.0, hazard=0.01,
                                         lag=3, max_hypotheses=4, calibrate=False))
        assert reply.code == ErrorCode.CANNOT_RESUME and reply.counter == 150
        with RigPublisher(second.ingest, timeout=30) as rig:
            opened = _open(rig, "victim", 2, first_counter=150)           # afresh, past the loss
            assert not opened.resumed and opened.next_counter == 150
            _send_durable(rig, "victim", 150, 50, 2)
    finally:
        assert second.stop() == 0
    with np.load(state / "other.ckpt.npz") as z:
        assert str(z["stream"]) == "other" and int(z["next_counter"]) == 250
    with np.load(state / "victim.ckpt.npz") as z:
        assert str(z["stream"]) == "victim" and int(z["next_counter"]) == 200


def test_a_rolled_back_checkpoint_is_refused_and_the_rig_is_told_its_acked_frames_are_lost(tmp_path):
    state, ports = tmp_path / "state", _ports()
    first = _daemon(state, ports)
    rig = RigPublisher(ports["ingest"], timeout=30)
    try:
        _open(rig, "rolled", 2)
        _send_durable(rig, "rolled", 0, 300, 2)
        first.stop()                                      # its final checkpoint: counter 299
        old = tmp_path / "old.ckpt.npz"
        shutil.copy(state / "rolled.ckpt.npz", old)
        first = _daemon(state, ports)
        _send_durable(rig, "rolled", 300, 300, 2)         # resumed, then acknowledged durably up to 599
        assert first.stop() == 0
        shutil.copy(old, state / "rolled.ckpt.npz")       # the rollback
        second = _daemon(state, ports)
        try:
            assert second.ready["restored_streams"] == []
            (line,) = _refused(second, "rolled")
            assert "older than the last one written" in line["reason"]
            assert line["acknowledged_next_counter"] == 600
            with pytest.raises(DaemonError) as info:      # not a silent gap over frames 300..599
                _send_durable(rig, "rolled", 600, 50, 2, timeout=10)
            assert info.value.code == ErrorCode.CANNOT_RESUME and info.value.counter == 600
            assert "cannot be resumed" in info.value.message
            assert second.metric("actseg_frames_in_total") == 0
        finally:
            assert second.stop() == 0
    finally:
        rig.close()
        first.stop()


def test_the_checkpoint_of_a_closed_stream_put_back_does_not_resurrect_it(tmp_path):
    state, ports = tmp_path / "state", _ports()
    first = _daemon(state, ports)
    try:
        with RigPublisher(first.ingest, timeout=30) as rig:
            _open(rig, "gone", 2)
            _send_durable(rig, "gone", 0, 150, 2)
            shutil.copy(state / "gone.ckpt.npz", tmp_path / "kept.ckpt.npz")
            rig.close_stream("gone")
    finally:
        assert first.stop() == 0
    assert not (state / "gone.ckpt.npz").exists()
    shutil.copy(tmp_path / "kept.ckpt.npz", state / "gone.ckpt.npz")
    second = _daemon(state, ports)
    try:
        assert second.ready["restored_streams"] == []
        assert "closed" in _refused(second, "gone")[0]["reason"]
    finally:
        assert second.stop() == 0


def test_a_state_dir_rolled_back_as_a_whole_is_caught_by_the_rig(tmp_path):
    """The journal rolls back with the files, so the daemon restores the old checkpoint; the rig, which was
    acknowledged further, refuses to resume behind its durable acks instead of re-sending past a gap."""
    state, ports = tmp_path / "state", _ports()
    first = _daemon(state, ports)
    rig = RigPublisher(ports["ingest"], timeout=30)
    try:
        _open(rig, "whole", 2)
        _send_durable(rig, "whole", 0, 300, 2)
        first.stop()
        shutil.copytree(state, tmp_path / "backup", ignore=shutil.ignore_patterns("daemon.lock"))
        first = _daemon(state, ports)
        _send_durable(rig, "whole", 300, 300, 2)
        assert first.stop() == 0
        shutil.rmtree(state)
        shutil.copytree(tmp_path / "backup", state)
        second = _daemon(state, ports)
        try:
            assert second.ready["restored_streams"] == ["whole"]
            with pytest.raises(DaemonError) as info:
                _send_durable(rig, "whole", 600, 50, 2, timeout=10)
            assert info.value.code == ErrorCode.CANNOT_RESUME and info.value.counter == 600
        finally:
            assert second.stop() == 0
    finally:
        rig.close()
        first.stop()
