"""Issue 18 item 7, with real processes on 127.0.0.1: Ctrl-C (SIGINT) or SIGTERM on `actseg replay --to` closes
the stream on the daemon (a subscriber sees stream_closed) and exits 130 / 143 with one line; with --resume the
stream stays open and the same command with --resume continues it to exactly the output of an uninterrupted
replay; a stream already open is refused with what to do; `actseg streams list|show|close` over the control
socket (close: stream_closed reason "closed_by_control")."""
from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from actseg.client.daemon_process import DaemonProcess
from actseg.client.rig import RigPublisher
from tests.helpers import CLI, finish, read_jsonl, start_watch, without_incarnation

MODEL = ["--order", "1", "--noise-sd", "0.1", "--coef-var", "10", "--hazard", "0.01", "--lag", "10",
         "--max-hypotheses", "16"]
DT = 1 / 100
T = 1000                                   # 10 s at speed 1
DAEMON = {"metrics": False}                # the conftest's daemon fixture


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    rng = np.random.default_rng(7)
    levels = np.repeat(rng.normal(0, 1.5, size=(10, 2)), T // 10, axis=0)
    path = tmp_path_factory.mktemp("rec") / "steps.npz"
    np.savez(path, X=levels + rng.normal(0, 0.1, size=(T, 2)), dt=DT)
    return path


def cli(*args, timeout=120):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout)


def said(err: str) -> list[str]:
    """stderr without the reader's notes about the input file (channels taken as they are)."""
    return [line for line in err.strip().splitlines() if not line.startswith("actseg replay: note:")]


def replay_proc(daemon, recording, stream, *extra):
    return subprocess.Popen([*CLI, "replay", str(recording), "--to", daemon.ingest, "--stream", stream, *MODEL,
                             *extra], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def interrupt_when_going(proc, out: Path, sig, updates=50, timeout=60):
    """Send `sig` once the subscriber has seen `updates` updates (the replay is well under way)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if out.exists() and sum(1 for x in out.read_text().splitlines() if '"update"' in x) >= updates:
            break
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.05)
    proc.send_signal(sig)
    _out, err = proc.communicate(timeout=30)
    return proc.returncode, err


def open_streams(daemon) -> dict:
    res = cli("streams", "list", "--control", daemon.control, "--json")
    assert res.returncode == 0, res.stderr
    return {s["stream"]: s for s in json.loads(res.stdout)["streams"]}


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupt_closes_the_stream_and_exits_128_plus_signal(daemon, recording, tmp_path, sig, code):
    stream = f"int-{sig.name.lower()}"
    out = tmp_path / "watch.jsonl"
    watch = start_watch(daemon, stream, out)
    replay = replay_proc(daemon, recording, stream, "--speed", "1")
    rc, err = interrupt_when_going(replay, out, sig)
    assert rc == code, err
    err_lines = said(err)
    assert len(err_lines) == 1 and "Traceback" not in err, err
    assert f"stream {stream} closed" in err_lines[0] and sig.name in err_lines[0]
    finish(watch)
    got = read_jsonl(out)
    assert got[-1]["type"] == "stream_closed" and got[-1]["reason"] == "close"
    assert 0 < got[-1]["frames"] < T
    assert stream not in open_streams(daemon)
    # the same command now starts afresh (nothing left open)
    again = cli("replay", str(recording), "--to", daemon.ingest, "--stream", stream, "--speed", "max", *MODEL)
    assert again.returncode == 0, again.stderr


def test_resume_continues_to_the_output_of_an_uninterrupted_replay(daemon, recording, tmp_path):
    stream = "resumed"
    out, local = tmp_path / "watch.jsonl", tmp_path / "local.jsonl"
    watch = start_watch(daemon, stream, out)
    replay = replay_proc(daemon, recording, stream, "--speed", "1", "--resume")
    rc, err = interrupt_when_going(replay, out, signal.SIGINT)
    assert rc == 130, err
    assert len(said(err)) == 1 and "left open" in err and "--resume" in err, err
    left = open_streams(daemon)[stream]
    assert 0 < left["next_counter"] < T
    # without --resume the same command is refused, and says what to do
    refused = cli("replay", str(recording), "--to", daemon.ingest, "--stream", stream, "--speed", "max", *MODEL)
    assert refused.returncode == 1
    (msg,) = said(refused.stderr)
    for hint in ("--resume", "another --stream", f"actseg streams close {stream}", "stream_idle_timeout"):
        assert hint in msg, msg
    done = cli("replay", str(recording), "--to", daemon.ingest, "--stream", stream, "--speed", "max", "--resume",
               *MODEL)
    assert done.returncode == 0, done.stderr
    assert f"resumed at frame {left['next_counter']}" in done.stderr
    finish(watch)
    res = cli("replay", str(recording), "--local", "--jsonl", str(local), "--stream", stream, *MODEL)
    assert res.returncode == 0, res.stderr
    assert without_incarnation(read_jsonl(out)) == without_incarnation(read_jsonl(local))
    assert read_jsonl(out)[-1]["frames"] == T


def test_streams_list_show_close(daemon, tmp_path):
    stream = "ctl"
    out = tmp_path / "watch.jsonl"
    watch = start_watch(daemon, stream, out)
    rig = RigPublisher(daemon.ingest, timeout=30)
    try:
        rig.open(stream, 2, DT, order=1, noise_sd=0.1, coef_var=10.0, hazard=0.01, lag=5, max_hypotheses=16,
                 decimation=1)
        X = np.repeat([[0.0, 0.0], [3.0, -3.0]], 100, axis=0)
        rig.send_batch(stream, X, np.arange(200) * DT)
        rig.flush(stream)
        listed = cli("streams", "list", "--control", daemon.control)
        assert listed.returncode == 0, listed.stderr
        row = next(line for line in listed.stdout.splitlines() if line.startswith(stream + " "))
        assert row.split()[1:4] == ["2", "5", "200"]
        shown = cli("streams", "show", stream, "--control", daemon.control)
        assert shown.returncode == 0, shown.stderr
        assert f"stream {stream}: dims 2" in shown.stdout and "next counter 200" in shown.stdout
        assert "boundary event" in shown.stdout
        as_json = json.loads(cli("streams", "show", stream, "--control", daemon.control, "--json").stdout)
        assert as_json["type"] == "snapshot_reply" and as_json["next_counter"] == 200
        closed = cli("streams", "close", stream, "--control", daemon.control)
        assert closed.returncode == 0, closed.stderr
        assert f"closed stream {stream}: 200 frames" in closed.stdout
        finish(watch)
        got = read_jsonl(out)
        assert got[-1]["type"] == "stream_closed" and got[-1]["reason"] == "closed_by_control"
        assert got[-1]["frames"] == 200
        assert any(x["type"] == "boundary" for x in got)
        assert stream not in open_streams(daemon)
        for action in ("show", "close"):
            gone = cli("streams", action, stream, "--control", daemon.control)
            assert gone.returncode == 1 and f"stream {stream} is not open" in gone.stderr
    finally:
        rig.close()
    nobody = cli("streams", "list", "--control", "tcp://127.0.0.1:1", "--timeout", "0.5")
    assert nobody.returncode == 1 and "no answer" in nobody.stderr


def test_resume_after_a_daemon_restart(recording, tmp_path):
    """A replay stopped with --resume continues with --resume after the daemon restarted on its --state-dir."""
    state = tmp_path / "state"
    stream = "restarted"
    first = DaemonProcess({"heartbeat": {"interval": 0.1}}, args=["--state-dir", str(state)], metrics=False).start()
    try:
        out = tmp_path / "watch.jsonl"
        watch = start_watch(first, stream, out)
        replay = replay_proc(first, recording, stream, "--speed", "1", "--resume")
        rc, err = interrupt_when_going(replay, out, signal.SIGINT)
        assert rc == 130 and "left open" in err, err
        watch.kill()
    finally:
        assert first.stop() == 0
    second = DaemonProcess({"heartbeat": {"interval": 0.1}}, args=["--state-dir", str(state)],
                           metrics=False).start()
    try:
        assert second.ready["restored_streams"] == [stream]
        done = cli("replay", str(recording), "--to", second.ingest, "--stream", stream, "--speed", "max",
                   "--resume", *MODEL)
        assert done.returncode == 0, done.stderr
        assert "resumed at frame" in done.stderr and f"daemon absorbed {T}" in done.stderr, done.stderr
        assert stream not in open_streams(second)
    finally:
        assert second.stop() == 0


def test_a_control_close_of_a_calibrating_stream_publishes_what_a_rigs_close_does(tmp_path):
    """The close arrives while the stream's fit is under way: the daemon answers once the fit and the replay are
    in, and the subscriber sees exactly what a rig's close gives (a local replay), but reason closed_by_control."""
    from actseg.client.control import ControlClient
    rng = np.random.default_rng(9)
    n = 1800
    X = np.cumsum(np.cumsum(rng.normal(scale=2e-4, size=(n, 3)), axis=0), axis=0)
    for b in range(150, n, 170):
        X[b:] += rng.normal(scale=0.05, size=3)
    path = tmp_path / "long.npz"
    np.savez(path, X=X, dt=1 / 120)
    with DaemonProcess({"heartbeat": {"interval": 0.1}, "calibration": {"max_hold_s": 600.0}},
                       metrics=False) as d:
        watched, local = tmp_path / "watch.jsonl", tmp_path / "local.jsonl"
        watch = start_watch(d, "selfcal", watched)
        with RigPublisher(d.ingest, timeout=60) as rig, ControlClient(d.control, timeout=120) as ctl:
            rig.open("selfcal", 3, 1 / 120, ["ch0", "ch1", "ch2"])
            ts = np.arange(n) * (1 / 120)          # as the replay's input reader makes them
            for i in range(0, n, 8):
                rig.send_batch("selfcal", X[i:i + 8], ts[i:i + 8])
            deadline = time.monotonic() + 60
            while ctl.snapshot("selfcal").next_counter < n:
                assert time.monotonic() < deadline
                time.sleep(0.02)
            closed = ctl.close_stream("selfcal")   # (about 5 s here: it waits for the fit, as a rig's would)
        assert closed.stream == "selfcal" and closed.next_counter == n
        finish(watch)
    res = cli("replay", str(path), "--local", "--jsonl", str(local), "--stream", "selfcal", "--batch", "8")
    assert res.returncode == 0, res.stderr
    got, want = without_incarnation(read_jsonl(watched)), without_incarnation(read_jsonl(local))
    assert got[-1]["reason"] == "closed_by_control" and want[-1]["reason"] == "close"
    got[-1]["reason"] = "close"
    assert got == want
    assert any(x["type"] == "stream_profile" and x["status"] == "calibrated" for x in got)
