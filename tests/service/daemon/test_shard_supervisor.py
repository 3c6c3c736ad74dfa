"""The shard supervisor with stand-in children (small Python programs that speak sd_notify as a daemon does), run
in this process: the watchdog it relays, restarts and the crash limit, signals passed on, exit statuses."""
from __future__ import annotations

import logging
import os
import signal
import socket
import sys
import threading
import time
from dataclasses import replace

import pytest

from actseg.service.daemon.config import Shards, load_config
from actseg.service.daemon.shard_supervisor import ShardSupervisor
from tests.helpers import free_shard_set

# argv: MODE LOG. Writes its watchdog environment to LOG, says READY=1, then pings (MODE "ping") or stays silent
# ("silent"); SIGTERM ends it with exit status 0, or 3 in MODE "fail-stop" (SIGINT would end it by a traceback).
CHILD = r"""
import os, signal, socket, sys, time
mode, log = sys.argv[1], sys.argv[2]
address = os.environ["NOTIFY_SOCKET"]
address = "\0" + address[1:] if address.startswith("@") else address
sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
signal.signal(signal.SIGTERM, lambda *_: sys.exit(3 if mode == "fail-stop" else 0))
with open(log, "a") as f:
    f.write(f"{os.getpid()} {os.environ.get('WATCHDOG_USEC')} {os.environ.get('WATCHDOG_PID')}\n")
sock.sendto(b"READY=1\nSTATUS=stand-in", address)
while True:
    time.sleep(0.05)
    if mode != "silent":
        sock.sendto(b"WATCHDOG=1", address)
"""


def two_shards(max_restarts: int = 5):
    first = free_shard_set(2)[0]
    cfg = load_config(None, {"metrics_port": 0, "ingest": first.ingest, "publish": first.publish,
                             "control": first.control, "shards.count": 2})
    return replace(cfg, shards=Shards(count=2, max_restarts=max_restarts, restart_window=60.0))


def systemd_socket(tmp_path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "notify.sock"))
    sock.setblocking(False)
    return sock


def received(sock) -> list[str]:
    out = []
    while True:
        try:
            out.append(sock.recv(4096).decode())
        except BlockingIOError:
            return out


@pytest.mark.timeout(60)
def test_a_ready_shard_that_stops_pinging_is_killed_restarted_and_then_given_up_on(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="actseg.shards")
    log = tmp_path / "children.log"
    notify = systemd_socket(tmp_path)
    environ = dict(os.environ, NOTIFY_SOCKET=str(tmp_path / "notify.sock"), WATCHDOG_USEC="1000000",
                   WATCHDOG_PID=str(os.getpid()))
    modes = {0: "ping", 1: "silent"}
    sup = ShardSupervisor(two_shards(max_restarts=1),
                          lambda i: [sys.executable, "-c", CHILD, modes[i], str(log)], environ=environ)
    t0 = time.monotonic()
    code = sup.run()
    took = time.monotonic() - t0
    notify_lines = [line for d in received(notify) for line in d.splitlines()]
    notify.close()
    assert code == 1
    # 1 s of silence, killed; 0.5 s backoff; 1 s of silence, killed again: the crash after 1 restart gives up
    assert 2.5 < took < 20
    killed = [r for r in caplog.records if r.msg.startswith("shard stopped pinging")]
    assert [r.shard for r in killed] == [1, 1] and all(1.0 <= r.silent_s < 3.0 for r in killed)
    crashes = [r for r in caplog.records if r.msg.startswith("shard crashed;")]
    assert [(r.shard, r.exit, r.restart_in_s) for r in crashes] == [(1, "killed by SIGKILL", 0.5)]
    (gave_up,) = [r for r in caplog.records if "giving up" in r.msg]
    assert gave_up.levelno == logging.CRITICAL and gave_up.shard == 1 and gave_up.exit == "killed by SIGKILL"
    # the children got the unit's watchdog period, not its pid (which is the supervisor's)
    starts = [line.split() for line in log.read_text().splitlines()]
    assert len(starts) == 3 and all(usec == "1000000" and pid == "None" for _, usec, pid in starts)
    # systemd heard READY=1 once (both shards ready), the supervisor's own pings, and STOPPING=1
    assert notify_lines.count("READY=1") == 1 and "WATCHDOG=1" in notify_lines and "STOPPING=1" in notify_lines
    assert notify_lines.index("READY=1") < notify_lines.index("STOPPING=1")
    assert not sup.children[0].proc and sup.children[0].exit_codes == [0]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("sig, second, want", [(signal.SIGTERM, "ping", 0), (signal.SIGINT, "ping", 0),
                                               (signal.SIGTERM, "fail-stop", 1)])
def test_sigterm_or_sigint_stops_every_shard_and_the_exit_status_says_whether_all_stopped_cleanly(tmp_path, sig,
                                                                                                second, want):
    log = tmp_path / "children.log"
    modes = {0: "ping", 1: second}
    environ = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC")}
    sup = ShardSupervisor(two_shards(), lambda i: [sys.executable, "-c", CHILD, modes[i], str(log)], environ=environ)

    def terminate_when_ready():
        deadline = time.monotonic() + 30
        while not sup.all_ready and time.monotonic() < deadline:
            time.sleep(0.02)
        os.kill(os.getpid(), sig)                   # the supervisor's handlers are in place while it runs

    threading.Thread(target=terminate_when_ready, daemon=True).start()
    previous = signal.getsignal(sig)
    assert sup.run() == want
    assert signal.getsignal(sig) is previous                     # put back
    assert [c.exit_codes for c in sup.children] == [[0], [0 if second == "ping" else 3]]
    pids = [int(line.split()[0]) for line in log.read_text().splitlines()]
    assert len(pids) == 2
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_a_single_daemons_checkpoints_in_the_state_dir_are_named_before_the_shards_start(tmp_path, caplog):
    (tmp_path / "rig-1.ckpt.npz").write_bytes(b"")
    cfg = replace(two_shards(), state_dir=str(tmp_path))
    sup = ShardSupervisor(cfg, lambda i: ["true"])
    with caplog.at_level(logging.WARNING, logger="actseg.shards"):
        sup.preflight()
    (warning,) = caplog.records
    assert "no shard restores" in warning.msg and warning.state_dir == str(tmp_path)
    assert [c.config.state_dir for c in sup.children] == [str(tmp_path / "shard-0"), str(tmp_path / "shard-1")]
    sup.close()
