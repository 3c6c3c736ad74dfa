"""CurveZMQ: `actseg keys`, a daemon with an allow-list, an allowed client that works end to end, an unknown
key and a plain client that are refused at the handshake (nothing they send reaches the daemon), SIGHUP
reloading the allow-list, and `actseg replay` / `actseg watch` with keys."""
import json
import os
import signal
import stat
import subprocess
import sys
import time

import numpy as np
import pytest

from actseg.client.cli.main import main as cli
from actseg.client.control import ControlClient
from actseg.client.curve import curve_context
from actseg.client.daemon_process import DaemonProcess
from actseg.client.errors import DaemonTimeout
from actseg.client.rig import RigPublisher
from actseg.client.subscriber import Subscriber
from actseg.protocol import StreamClosed, Update
from actseg.service import GaussWishartPoly, OnlineSegmenter
from tests.helpers import motion

DIMS, LAG, DT, R = 3, 6, 1 / 120, 32


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    d = tmp_path_factory.mktemp("curve")
    assert cli(["keys", "create", "server", "rig-ok", "rig-late", "stranger", "--dir", str(d / "keys")]) == 0
    assert cli(["keys", "allow", str(d / "keys" / "rig-ok.key"), "--clients-dir", str(d / "clients")]) == 0
    return d


@pytest.fixture(scope="module")
def daemon_options(keys):
    """The conftest's daemon, with the server key and the allow-list."""
    args = ["--curve-secret-key", str(keys / "keys" / "server.key_secret"),
            "--curve-allowed-clients", str(keys / "clients")]
    return {"args": args}


def ctx_for(keys, name):
    return curve_context(keys / "keys" / f"{name}.key_secret", keys / "keys" / "server.key")


def test_keys_command_writes_a_private_secret_and_refuses_to_allow_it(keys, capsys):
    secret = keys / "keys" / "rig-ok.key_secret"
    assert stat.S_IMODE(secret.stat().st_mode) == 0o600
    assert stat.S_IMODE((keys / "keys" / "rig-ok.key").stat().st_mode) == 0o644
    assert sorted(p.name for p in (keys / "clients").iterdir()) == ["rig-ok.key"]
    assert cli(["keys", "allow", str(secret), "--clients-dir", str(keys / "clients")]) == 1
    assert cli(["keys", "create", "rig-ok", "--dir", str(keys / "keys")]) == 1        # no silent overwrite
    capsys.readouterr()
    assert cli(["keys", "show", str(keys / "keys" / "rig-ok.key")]) == 0
    public = capsys.readouterr().out.strip()
    assert len(public) == 40 and public in (keys / "keys" / "rig-ok.key").read_text()


def test_allowed_client_streams_and_subscribes_exactly(daemon, keys):
    X = motion(120)
    ctx = ctx_for(keys, "rig-ok")
    with Subscriber(daemon.publish, ["secure"], context=ctx) as sub, \
            RigPublisher(daemon.ingest, context=ctx) as rig:
        assert sub.wait_ready(10)
        rig.open("secure", DIMS, DT, lag=LAG, max_hypotheses=R, order=3, decimation=1)   # the paper's, as below
        rig.send_batch("secure", X, np.arange(len(X)) * DT)
        assert rig.close_stream("secure").frames == len(X)
        msgs = []
        while not (msgs and isinstance(msgs[-1], StreamClosed)):
            m = sub.recv(timeout=10)
            assert m is not None
            msgs.append(m)
    with ControlClient(daemon.control, context=ctx) as ctl:
        assert ctl.status().frames_in >= len(X)
    ctx.term()
    Q = OnlineSegmenter(GaussWishartPoly(dims=DIMS, order=3, dt=DT), lag=LAG, max_hypotheses=R).run(X)
    assert np.array_equal(np.concatenate([m.p for m in msgs if isinstance(m, Update)]), Q[:, LAG])


def test_unknown_key_and_plain_client_are_refused_at_the_handshake(daemon, keys):
    auth_before = daemon.metric("actseg_disconnects_total", 'cause="auth_failed",socket="ingest"')
    frames_before = daemon.metric("actseg_frames_in_total")
    ctx = ctx_for(keys, "stranger")
    with RigPublisher(daemon.ingest, context=ctx, timeout=1.5) as rig:
        with pytest.raises(DaemonTimeout):
            rig.open("intruder", DIMS, DT, max_hypotheses=4)
        rig.core.register_open("intruder", DIMS, 0)
        with pytest.raises(DaemonTimeout):      # refused keys leave no connection: sends block, then time out
            rig.send_batch("intruder", motion(20), np.arange(20) * DT)
            rig.flush("intruder", timeout=1.0)
    with Subscriber(daemon.publish, None, context=ctx) as eavesdropper:
        assert not eavesdropper.wait_ready(1.0)                              # not even heartbeats
    ctx.term()
    with RigPublisher(daemon.ingest, timeout=1.0) as plain:                  # no keys at all
        with pytest.raises(DaemonTimeout):
            plain.open("plain", DIMS, DT, max_hypotheses=4)
    ok = ctx_for(keys, "rig-ok")
    with ControlClient(daemon.control, context=ok) as ctl:
        names = [s["stream"] for s in ctl.list_streams()]
    ok.term()
    assert "intruder" not in names and "plain" not in names
    assert daemon.metric("actseg_frames_in_total") == frames_before
    assert daemon.metric("actseg_disconnects_total", 'cause="auth_failed",socket="ingest"') > auth_before
    assert daemon.metric("actseg_disconnects_total", 'cause="handshake_failed",socket="ingest"') >= 1
    assert any(r.get("cause") == "auth_failed" for r in daemon.logs())
    assert daemon.proc.poll() is None


def test_sighup_reloads_the_allow_list(daemon, keys):
    ctx = ctx_for(keys, "rig-late")
    with RigPublisher(daemon.ingest, context=ctx, timeout=1.0) as rig:
        with pytest.raises(DaemonTimeout):
            rig.open("late-key", DIMS, DT, max_hypotheses=4)
    assert cli(["keys", "allow", str(keys / "keys" / "rig-late.key"), "--clients-dir", str(keys / "clients")]) == 0
    os.kill(daemon.pid, signal.SIGHUP)
    deadline = time.monotonic() + 5
    while not any(r.get("msg") == "curve allow-list reloaded" for r in daemon.logs()):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    with RigPublisher(daemon.ingest, context=ctx, timeout=10) as rig:       # a new connection: admitted now
        rig.open("late-key", DIMS, DT, max_hypotheses=4)
        rig.send_batch("late-key", motion(10), np.arange(10) * DT)
        assert rig.close_stream("late-key").frames == 10
    ctx.term()


def test_replay_and_watch_commands_with_keys(daemon, keys, tmp_path):
    rec = tmp_path / "session.npz"
    X = motion(90, seed=5)
    np.savez(rec, X=X, dt=DT)
    k = keys / "keys"
    curve = ["--curve-key", str(k / "rig-ok.key_secret"), "--curve-server-key", str(k / "server.key")]
    out = tmp_path / "watch.jsonl"
    watch = subprocess.Popen([sys.executable, "-m", "actseg.client.cli", "watch", "--from", daemon.publish,
                              "--stream", "cli-secure", "--jsonl", str(out), "--until-closed", "--idle-timeout",
                              "20", *curve], stderr=subprocess.PIPE, text=True)
    try:
        assert "subscribed" in watch.stderr.readline()
        replay = subprocess.run([sys.executable, "-m", "actseg.client.cli", "replay", str(rec), "--to",
                                 daemon.ingest, "--stream", "cli-secure", "--speed", "max", "--lag", str(LAG),
                                 "--max-hypotheses", str(R), "--order", "3", "--decimation", "1", *curve], capture_output=True, text=True, timeout=60)
        assert replay.returncode == 0, replay.stderr
        assert watch.wait(30) == 0
    finally:
        if watch.poll() is None:
            watch.kill()
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    p = [r["p"] for r in rows if r["type"] == "update"]
    Q = OnlineSegmenter(GaussWishartPoly(dims=DIMS, order=3, dt=DT), lag=LAG, max_hypotheses=R).run(X)
    assert p == Q[:, LAG].tolist()
    bad = subprocess.run([sys.executable, "-m", "actseg.client.cli", "replay", str(rec), "--to", daemon.ingest,
                          "--stream", "cli-x", "--speed", "max", "--timeout", "1.5",
                          "--curve-key", str(k / "stranger.key_secret"), "--curve-server-key", str(k / "server.key")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode != 0


def test_plain_is_the_default(tmp_path):
    from actseg.service.daemon.config import load_config
    assert load_config(None).curve.server_secret_key is None
    with DaemonProcess({}, metrics=False) as d, RigPublisher(d.ingest) as rig:   # no keys anywhere
        rig.open("plain", DIMS, DT, max_hypotheses=4)
        assert rig.close_stream("plain").frames == 0
