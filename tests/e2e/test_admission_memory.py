"""Engine-memory admission with real daemons: a daemon-wide budget checked at `open` and at the restore after a
restart, and a per-peer share of the streams.

The budget in these daemons is small ([limits] max_engine_bytes): room for a few streams of the settings below.
Without a daemon-wide budget every open under the per-stream limit is admitted, and a restart restores every
checkpoint whatever memory that takes (a container's memory limit then kills the daemon at every start).
"""
from pathlib import Path

import numpy as np
import pytest
import zmq

from actseg.client.control import ControlClient
from actseg.client.daemon_process import DaemonProcess
from actseg.client.errors import DaemonError
from actseg.client.rig import RigPublisher
from actseg.protocol import REPLY, ErrorCode, ErrorMessage, Open, Opened, encode
from actseg.protocol.codec import decode
from actseg.service.daemon.config import PAPER_DEFAULTS, Limits
from actseg.protocol.settings import StreamSettings
from actseg.service.stream.settings import engine_bytes, resolve_settings

DIMS, DT, LAG, R = 16, 1 / 120, 60, 1024
NEED = engine_bytes(resolve_settings(StreamSettings(DIMS, DT, lag=LAG, max_hypotheses=R), PAPER_DEFAULTS, Limits()))
MODEL = {"order": 3, "noise_sd": 0.05, "coef_var": 160.0, "hazard": 1 / 120, "lag": 30, "analysis_fps": 0.0,
         "calibrate": "never"}


def config(streams_fitting: int, **limits) -> dict:
    return {"model": MODEL, "heartbeat": {"interval": 0.2},
            "limits": {"max_engine_bytes": streams_fitting * NEED + NEED // 2, "stream_idle_timeout": 0.0,
                       **limits}}


def open_stream(rig, name):
    return rig.open(name, DIMS, DT, lag=LAG, max_hypotheses=R)


def test_open_beyond_the_engine_budget_is_refused_and_a_close_makes_room():
    with DaemonProcess(config(3)) as d, RigPublisher(d.ingest, timeout=20) as rig, \
            ControlClient(d.control) as ctl:
        for i in range(3):
            open_stream(rig, f"s{i}")
        with pytest.raises(DaemonError) as refused:
            open_stream(rig, "s3")
        assert refused.value.code == ErrorCode.MEMORY_BUDGET and "max_engine_bytes" in refused.value.message
        status = ctl.status()
        assert status.streams == 3 and status.engine_bytes == 3 * NEED
        assert status.engine_budget == 3 * NEED + NEED // 2 and status.left_on_disk == 0
        assert d.metric("actseg_admission_refused_total", 'reason="memory_budget"') == 1
        assert d.metric("actseg_engine_bytes") == 3 * NEED
        # a resume of an open stream is never refused; a close gives its memory back
        assert open_stream(rig, "s0").resumed
        rig.close_stream("s1")
        assert not open_stream(rig, "s3").resumed
        assert ctl.status().engine_bytes == 3 * NEED


def test_restore_admits_only_the_budget_and_leaves_the_rest_on_disk(tmp_path):
    state = str(tmp_path / "state")
    with DaemonProcess({**config(5), "state_dir": state}) as d, RigPublisher(d.ingest, timeout=20) as rig:
        X = np.random.default_rng(0).normal(size=(40, DIMS))
        for i in range(5):
            open_stream(rig, f"s{i}")
            rig.send_batch(f"s{i}", X, ts=np.arange(40) * DT)
            rig.flush(f"s{i}", 10)
    files = sorted(p.name for p in Path(state).glob("*.ckpt.npz"))
    assert len(files) == 5

    # a daemon with room for two: two streams restored, three left on disk (untouched), and it says so
    with DaemonProcess({**config(2), "state_dir": state}) as d, ControlClient(d.control) as ctl:
        assert len(d.ready["restored_streams"]) == 2 and len(d.ready["left_on_disk"]) == 3
        status = ctl.status()
        assert status.streams == 2 and status.left_on_disk == 3 and status.engine_bytes == 2 * NEED
        assert d.metric("actseg_streams_left_on_disk") == 3
        left = [rec["stream"] for rec in d.logs() if rec.get("msg") == "stream left on disk: not restored"]
        assert sorted(left) == sorted(d.ready["left_on_disk"])
        assert sorted(p.name for p in Path(state).glob("*.ckpt.npz")) == files
        # a stream left on disk resumes from its checkpoint once a close makes room, never afresh
        with RigPublisher(d.ingest, timeout=20) as rig:
            waiting = d.ready["left_on_disk"][0]
            with pytest.raises(DaemonError) as refused:
                open_stream(rig, waiting)
            assert refused.value.code == ErrorCode.MEMORY_BUDGET
            ctl.close_stream(d.ready["restored_streams"][0])
            opened = open_stream(rig, waiting)
            assert opened.resumed and opened.next_counter == 40
            assert ctl.status().left_on_disk == 2

    # a daemon with more memory gets every stream back
    with DaemonProcess({**config(8), "state_dir": state}) as d:
        assert len(d.ready["restored_streams"]) == 4 and d.ready["left_on_disk"] == []


def _raw_open(endpoint: str, source: str, name: str, ctx):
    """An `open` from a DEALER whose connection leaves from `source` (another loopback address: another peer)."""
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    host_port = endpoint[len("tcp://"):]
    sock.connect(f"tcp://{source}:0;{host_port}")
    sock.send(encode(Open(name, DIMS, DT, lag=LAG, max_hypotheses=R)))
    assert sock.poll(20000), "no reply"
    return sock, decode(sock.recv(), REPLY)


def test_one_peer_holds_at_most_its_share_of_the_streams():
    """peer_share 0.5 of 4 streams: one peer (its TCP address; quota_local_peers applies it on loopback) gets 2,
    and a peer from another address still gets its 2."""
    ctx = zmq.Context()
    socks = []
    try:
        with DaemonProcess(config(8, max_streams=4, peer_share=0.5, quota_local_peers=True)) as d:
            got = []
            for i in range(3):
                sock, reply = _raw_open(d.ingest, "127.0.0.1", f"a{i}", ctx)
                socks.append(sock)
                got.append(reply)
            assert [type(r) for r in got[:2]] == [Opened, Opened]
            assert isinstance(got[2], ErrorMessage) and got[2].code == ErrorCode.PEER_QUOTA
            for i in range(2):
                sock, reply = _raw_open(d.ingest, "127.0.0.2", f"b{i}", ctx)
                socks.append(sock)
                assert isinstance(reply, Opened), reply
            assert d.metric("actseg_admission_refused_total", 'reason="peer_streams"') == 1
    finally:
        for s in socks:
            s.close()
        ctx.term()
