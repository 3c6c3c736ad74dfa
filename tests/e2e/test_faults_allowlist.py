"""Issue 16 item 8: a file in the Curve allow-list directory that is not a certificate does not block a
revocation. With a junk `.key` next to the certificates, SIGHUP still re-reads the list (the junk file is
skipped and logged) and the revoked key is refused on new connections to all three sockets, while the key still
allowed keeps working (a real `actseg serve` with Curve on 127.0.0.1)."""
from __future__ import annotations

import os
import signal
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from actseg.client.cli.main import main as cli
from actseg.client.control import ControlClient
from actseg.client.curve import curve_context
from actseg.client.daemon_process import DaemonProcess
from actseg.client.errors import DaemonTimeout
from actseg.client.rig import RigPublisher
from actseg.client.subscriber import Subscriber


def _ctx(keys, name):
    return curve_context(keys / f"{name}.key_secret", keys / "server.key")


def _admits_ingest(d, ctx, name) -> bool:
    with RigPublisher(d.ingest, context=ctx, timeout=2.0) as rig:
        try:
            rig.open(f"s-{name}", 2, 0.01, max_hypotheses=4, order=1, calibrate=False)
            return True
        except DaemonTimeout:
            return False


def _admits_control(d, ctx, name) -> bool:
    with ControlClient(d.control, context=ctx, timeout=2.0) as ctl:
        try:
            ctl.status()
            return True
        except DaemonTimeout:
            return False


def _admits_publish(d, ctx, name) -> bool:
    with Subscriber(d.publish, None, context=ctx) as sub:
        return sub.wait_ready(2.0)


def _admitted(d, keys, name) -> dict:
    """Which sockets admit a new connection with this key. The three are tried at once, each on a socket of its
    own: a refused one is known only when its 2 s run out."""
    ctx = _ctx(keys, name)
    probes = {"ingest": _admits_ingest, "control": _admits_control, "publish": _admits_publish}
    try:
        with ThreadPoolExecutor(len(probes)) as pool:
            futures = {socket: pool.submit(probe, d, ctx, name) for socket, probe in probes.items()}
            return {socket: future.result() for socket, future in futures.items()}
    finally:
        ctx.term()


def _sighup_and_wait(d, msg, before):
    os.kill(d.pid, signal.SIGHUP)
    deadline = time.monotonic() + 10
    while sum(r.get("msg") == msg for r in d.logs()) <= before:
        assert time.monotonic() < deadline, d.lines[-10:]
        time.sleep(0.05)


def test_revocation_applies_with_a_junk_file_in_the_allow_list(tmp_path):
    keys, clients = tmp_path / "keys", tmp_path / "clients"
    assert cli(["keys", "create", "server", "rig-a", "rig-b", "--dir", str(keys)]) == 0
    for name in ("rig-a", "rig-b"):
        assert cli(["keys", "allow", str(keys / f"{name}.key"), "--clients-dir", str(clients)]) == 0
    args = ["--curve-secret-key", str(keys / "server.key_secret"), "--curve-allowed-clients", str(clients)]
    with DaemonProcess({"heartbeat": {"interval": 0.1}}, args=args) as d:
        assert _admitted(d, keys, "rig-b") == {"ingest": True, "control": True, "publish": True}
        (clients / "notes.key").write_text("this is not a certificate\n")
        (clients / "rig-b.key").unlink()                                  # the revocation
        _sighup_and_wait(d, "curve allow-list reloaded", 0)
        assert _admitted(d, keys, "rig-b") == {"ingest": False, "control": False, "publish": False}
        assert _admitted(d, keys, "rig-a") == {"ingest": True, "control": True, "publish": True}
        skipped = [r for r in d.logs() if r.get("msg") == "allow-list file skipped"]
        assert skipped and "notes.key" in skipped[0]["error"]
        assert not any(r.get("msg") == "allow-list not reloaded" for r in d.logs())
        reloaded = [r for r in d.logs() if r.get("msg") == "curve allow-list reloaded"][-1]
        assert reloaded["allowed_clients"] == 1 and reloaded["revoked"] == 1
        assert d.proc.poll() is None
