"""Incarnations end to end with real processes on loopback: `actseg serve`, the client library's Subscriber and
`actseg watch --jsonl`.

A stream closed and opened again under the same id with other dims is a new incarnation: its sequence numbers
start again at 0, and the subscriber and watch deliver its updates (instead of dropping them as already seen).
A daemon restarted on its state directory resumes the stream under the same incarnation.
"""
import json
import signal
import subprocess
import sys
import time

import numpy as np
import zmq

from actseg.client.daemon_process import DaemonProcess, free_port
from actseg.client.rig import RigPublisher
from actseg.client.subscriber import SequenceGap, Subscriber
from actseg.protocol import DaemonHeartbeat, StreamClosed, StreamOpened, Update

CLI = [sys.executable, "-m", "actseg.client.cli"]
FIXED = {"order": 1, "lag": 3, "max_hypotheses": 16, "decimation": 1}     # fixed settings: no calibration
DT = 1 / 100


def motion(T, dims, seed):
    return np.cumsum(np.random.default_rng(seed).normal(scale=0.05, size=(T, dims)), axis=0)


def send(rig, stream, X, first=0, batch=5):
    ts = (first + np.arange(X.shape[0])) * DT
    for i in range(0, X.shape[0], batch):
        rig.send_batch(stream, X[i:i + batch], ts[i:i + batch])
    rig.flush(stream)


def collect_until_closed(sub, closes: int, timeout: float = 60.0) -> list:
    msgs, deadline = [], time.monotonic() + timeout
    while sum(isinstance(m, StreamClosed) for m in msgs) < closes:
        assert time.monotonic() < deadline, [type(m).__name__ for m in msgs]
        msg = sub.recv(timeout=0.5)
        if msg is not None and not isinstance(msg, DaemonHeartbeat):
            msgs.append(msg)
    return msgs


def update_rows(msgs) -> int:
    return sum(m.p.shape[0] for m in msgs if isinstance(m, Update))


def after_second_open(msgs) -> list:
    opens = [i for i, m in enumerate(msgs) if isinstance(m, StreamOpened)]
    assert len(opens) == 2, [type(m).__name__ for m in msgs]
    return msgs[opens[1]:]


def interruptible():
    """Run in `actseg watch` before exec: SIGINT back to its default, so that Python turns it into
    KeyboardInterrupt. A suite started as a background job of a script (`make test &`) runs with SIGINT ignored,
    children inherit that, and Python installs no KeyboardInterrupt handler for an ignored SIGINT: watch would
    then go on until its idle timeout instead of stopping as Ctrl-C stops it."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_a_reopened_stream_with_other_dims_reaches_the_subscriber_and_watch(tmp_path):
    out = tmp_path / "watch.jsonl"
    with DaemonProcess({"heartbeat": {"interval": 0.1}}, metrics=False) as d, \
            Subscriber(d.publish, ["rig"], report_gaps=True) as sub:
        assert sub.wait_ready(20)
        watch = subprocess.Popen([*CLI, "watch", "--from", d.publish, "--stream", "rig", "--jsonl", str(out),
                                  "--idle-timeout", "60"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                 text=True, preexec_fn=interruptible)
        assert "subscribed" in watch.stderr.readline()
        with RigPublisher(d.ingest) as rig:
            first = rig.open("rig", 3, DT, **FIXED)
            send(rig, "rig", motion(60, 3, 1))          # the first incarnation's seq runs well past the second's
            rig.close_stream("rig")
            second = rig.open("rig", 5, DT, **FIXED)
            send(rig, "rig", motion(30, 5, 2))
            rig.close_stream("rig")
        msgs = collect_until_closed(sub, 2)
        deadline = time.monotonic() + 30                 # watch writes its lines within a quarter of a second
        while out.read_text().count('"stream_closed"') < 2 if out.exists() else True:
            assert time.monotonic() < deadline and watch.poll() is None
            time.sleep(0.05)
        watch.send_signal(signal.SIGINT)
        _, err = watch.communicate(timeout=30)
        assert watch.returncode == 0, err

    # the subscriber delivered the second incarnation: its stream_opened (seq 0, dims 5) and every update row
    later = after_second_open(msgs)
    assert later[0].dims == 5 and later[0].seq == 0 and update_rows(later) == 30
    assert update_rows(msgs) == 60 + 30 and not [m for m in msgs if isinstance(m, SequenceGap)]
    assert not first.resumed and not second.resumed and second.incarnation > first.incarnation
    assert [m.incarnation for m in msgs] == [first.incarnation] * (len(msgs) - len(later)) + \
        [second.incarnation] * len(later)
    assert sub.tracker.incarnations == 1 and sub.tracker.stale == 0

    # watch wrote both incarnations' lines and said it followed the new one
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    opened = [r for r in rows if r["type"] == "stream_opened"]
    assert [(r["dims"], r["seq"], r["incarnation"]) for r in opened] == [(3, 0, first.incarnation),
                                                                         (5, 0, second.incarnation)]
    second_rows = [r for r in rows if r["incarnation"] == second.incarnation]
    assert [r["frame"] for r in second_rows if r["type"] == "update"] == list(range(30))
    assert len([r for r in rows if r["type"] == "update"]) == 90
    assert f"re-opened (incarnation {second.incarnation}" in err


def test_a_restart_that_resumes_the_stream_keeps_its_incarnation(tmp_path):
    eps = {name: f"tcp://127.0.0.1:{free_port()}" for name in ("ingest", "publish", "control")}
    args = [a for name, ep in eps.items() for a in (f"--{name}", ep)] + ["--state-dir", str(tmp_path / "state")]
    config = {"heartbeat": {"interval": 0.1}, "checkpoint": {"every_frames": 10, "every_seconds": 0.2}}
    ctx = zmq.Context()
    ctx.setsockopt(zmq.RECONNECT_IVL, 10)
    sub = Subscriber(eps["publish"], ["kept"], context=ctx, report_gaps=True, include_heartbeats=True)
    try:
        with DaemonProcess(config, args=args, metrics=False) as d:
            assert sub.wait_ready(20)
            with RigPublisher(d.ingest) as rig:
                first = rig.open("kept", 2, DT, **FIXED)
                send(rig, "kept", motion(40, 2, 3))
            before = []
            while not any(isinstance(m, Update) and m.frame + m.p.shape[0] >= 40 for m in before):
                msg = sub.recv(timeout=10)
                assert msg is not None
                before.append(msg)
        # SIGTERM: a final checkpoint, the stream stays open; the daemon comes back on the same endpoints
        with DaemonProcess(config, args=args, metrics=False) as d:
            started = time.time()                         # the first daemon has exited: later beats are the new one's
            while True:                                   # the subscription reaches the new daemon
                msg = sub.recv(timeout=10)
                assert msg is not None
                if isinstance(msg, DaemonHeartbeat) and msg.t > started:
                    break
            with RigPublisher(d.ingest) as rig:
                again = rig.open("kept", 2, DT, **FIXED)
                assert again.resumed and again.next_counter == 40
                send(rig, "kept", motion(60, 2, 3)[40:], first=40)
                rig.close_stream("kept")
                reopened = rig.open("kept", 2, DT, **FIXED)
                rig.close_stream("kept")
            after = [m for m in collect_until_closed(sub, 2) if not isinstance(m, DaemonHeartbeat)]
    finally:
        sub.close()
        ctx.term()
    assert again.incarnation == first.incarnation and reopened.incarnation > first.incarnation
    resumed = after[:next(i for i, m in enumerate(after) if isinstance(m, StreamClosed)) + 1]
    assert {m.incarnation for m in resumed} == {first.incarnation}
    # the resumed stream's seq goes on from before the restart, and every frame after it reached the subscriber
    last_seq = max(m.seq for m in before if not isinstance(m, DaemonHeartbeat))
    assert resumed[0].seq == last_seq + 1 and update_rows(resumed) == 20
    assert not [m for m in before + after if isinstance(m, SequenceGap)]
    assert isinstance(after[-1], StreamClosed) and after[-1].incarnation == reopened.incarnation
    assert after[-1].seq > 0 and after[len(resumed)].seq == 0     # the re-opened one starts at seq 0
