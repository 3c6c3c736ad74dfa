"""`actseg serve --shards N` end to end, with real processes on loopback: the supervisor comes up with N daemons
and says the shard set once all are ready (also to systemd); each shard is a daemon of its own (status, metrics,
state directory, its share of the engine memory); `kill -9` of one shard restarts it and its stream ends with
exactly the numbers of an uninterrupted run while a stream on another shard goes on untouched; SIGTERM stops
them all with exit 0; a shard that cannot start again ends the supervisor after [shards] max_restarts restarts.
"""
from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import threading
import time
from contextlib import ExitStack
from pathlib import Path
from urllib.request import urlopen

import numpy as np
import pytest

from actseg.client.control import ControlClient
from actseg.client.daemon_process import write_toml
from actseg.client.rig import RigPublisher
from actseg.client.subscriber import SequenceGap, Subscriber
from actseg.protocol import StreamClosed
from actseg.protocol.shards import ShardSet
from actseg.service import GaussWishartPoly, OnlineSegmenter
from actseg.service.daemon.admission import BUDGET_FRACTION, memory_limit
from tests.helpers import CLI, free_shard_set, motion, quick_reconnect_context, updates_by_frame

DIMS, LAG, R, DT = 3, 6, 32, 1 / 120
QUICK = {"heartbeat": {"interval": 0.1}, "shutdown": {"drain_timeout": 3.0}}
# fixed settings at the input's rate: the uninterrupted run is OnlineSegmenter.run itself
FIXED_MODEL = {"model": {"order": 3, "noise_sd": 0.05, "coef_var": 160.0, "hazard": 1 / 120, "lag": LAG,
                         "analysis_fps": 0.0}}


def free_consecutive_ports(count: int) -> int:
    """The first of `count` consecutive loopback ports free now (metrics ports: shard i serves on first + i),
    below the ephemeral range as free_shard_set's."""
    for _ in range(100):
        first = random.randrange(10_000, 30_000)
        try:
            with ExitStack() as held:
                for port in range(first, first + count):
                    held.enter_context(socket.socket()).bind(("127.0.0.1", port))
        except OSError:
            continue
        return first
    raise RuntimeError(f"no {count} consecutive free ports")


class Supervisor:
    """`actseg serve --shards N` as a child process; its stderr (every shard's and its own JSON lines) in
    `lines`."""

    def __init__(self, tmp_path: Path, count: int, config: dict, metrics: bool = False, env: dict | None = None):
        self.count = count
        self.base = int(free_shard_set(count)[0].ingest.rsplit(":", 1)[1])
        self.metrics_base = free_consecutive_ports(count) if metrics else 0
        self.state_dir = tmp_path / "state"
        cfg = tmp_path / "actseg.toml"
        write_toml(config, cfg)
        self.argv = [*CLI, "serve", "--config", str(cfg), "--shards", str(count), "--state-dir", str(self.state_dir),
                     "--ingest", f"tcp://127.0.0.1:{self.base}", "--publish", f"tcp://127.0.0.1:{self.base + 1}",
                     "--control", f"tcp://127.0.0.1:{self.base + 2}", "--metrics-port", str(self.metrics_base)]
        self.env = dict(os.environ, OMP_NUM_THREADS="1", **(env or {}))
        self.lines: list[dict] = []
        self.proc = None

    def start(self) -> "Supervisor":
        self.proc = subprocess.Popen(self.argv, env=self.env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True)

        def pump():
            for line in self.proc.stderr:
                self.lines.append(json.loads(line))        # every line is a JSON object, or this fails

        threading.Thread(target=pump, daemon=True).start()
        return self

    def wait_for(self, test, timeout: float, what: str) -> dict:
        deadline = time.monotonic() + timeout
        seen = 0
        while time.monotonic() < deadline:
            lines = list(self.lines)
            for rec in lines[seen:]:
                if test(rec):
                    return rec
            seen = len(lines)
            if self.proc.poll() is not None and seen == len(self.lines):
                break
            time.sleep(0.05)
        tail = "\n".join(json.dumps(r) for r in self.lines[-20:])
        raise AssertionError(f"no {what} (exit status {self.proc.poll()}):\n{tail}")

    def wait_ready(self, timeout: float = 120) -> dict:
        return self.wait_for(lambda r: r.get("msg") == "shards ready", timeout, "'shards ready' line")

    @property
    def shards(self) -> ShardSet:
        return ShardSet.on_one_host(self.count, base_port=self.base)

    def stop(self, timeout: float = 30) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout)
        finally:
            self.kill()

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def stream_on(shards: ShardSet, shard: int, prefix: str) -> str:
    return next(s for s in (f"{prefix}-{k}" for k in range(1000)) if shards.shard_for(s) == shard)


@pytest.mark.timeout(150)
def test_three_shards_come_up_as_three_daemons_say_the_set_and_stop_on_sigterm(tmp_path):
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify.sock"))
    notify.settimeout(0.2)
    sup = Supervisor(tmp_path, 3, QUICK, metrics=True, env={"NOTIFY_SOCKET": str(tmp_path / "notify.sock")})
    try:
        sup.start()
        ready = sup.wait_ready()
        # READY=1 reaches systemd once, after the last shard was ready (the line is logged just before it)
        datagrams = []
        while len(datagrams) < 1:
            try:
                datagrams.append(notify.recv(4096).decode())
            except socket.timeout:
                assert sup.proc.poll() is None
        assert datagrams[0].startswith("READY=1\n")
        shard_ready = [r for r in sup.lines if r.get("msg") == "shard ready"]
        assert sorted(r["shard"] for r in shard_ready) == [0, 1, 2]
        assert sup.lines.index(ready) > max(sup.lines.index(r) for r in shard_ready)
        # the set, as clients take it: three daemons 10 ports apart
        assert ready["shards"] == sup.shards.to_text() == ",".join(
            f"tcp://127.0.0.1:{sup.base + 10 * i}" for i in range(3))
        assert ShardSet.parse(ready["shards"]) == sup.shards
        pids = ready["pids"]
        assert len(set(pids)) == 3 and all(alive(p) for p in pids)
        assert ready["state_dirs"] == [str(sup.state_dir / f"shard-{i}") for i in range(3)]
        # each shard is its own daemon: status, metrics on metrics_port + i, its own state directory (locked)
        # and a third of the host's engine memory (n shards together promise what one daemon would)
        limit = memory_limit()
        for i, shard in enumerate(sup.shards):
            with ControlClient(shard.control, timeout=10) as ctl:
                status = ctl.status()
            assert status.streams == 0 and status.durable is True
            if limit:
                assert status.engine_budget == int(BUDGET_FRACTION * limit) // 3
            with urlopen(f"http://127.0.0.1:{sup.metrics_base + i}/metrics", timeout=5) as r:
                assert b"actseg_engine_threads" in r.read()
            assert (sup.state_dir / f"shard-{i}" / "daemon.lock").read_text().strip() == str(pids[i])
        daemon_ready = {r["shard"]: r for r in sup.lines if r.get("msg") == "ready"}
        assert {i: (r["pid"], r["ingest"], r["publish"], r["control"]) for i, r in daemon_ready.items()} == {
            i: (pids[i], s.ingest, s.publish, s.control) for i, s in enumerate(sup.shards)}
        # SIGTERM: passed to every shard, which drains, checkpoints and exits; the supervisor exits 0
        t0 = time.monotonic()
        assert sup.stop(timeout=30) == 0
        assert time.monotonic() - t0 < QUICK["shutdown"]["drain_timeout"] + 10
        assert not any(alive(p) for p in pids)
        while True:
            try:
                datagrams.append(notify.recv(4096).decode())
            except socket.timeout:
                break
        assert "STOPPING=1" in datagrams[1:]
    finally:
        sup.kill()
        notify.close()
    stopped = [r for r in sup.lines if r.get("msg") == "stopped"]
    assert sorted(r["shard"] for r in stopped) == [0, 1, 2]
    assert sup.lines[-1]["msg"] == "shards stopped" and sup.lines[-1]["exit"] == 0
    # every line of a shard's daemon says which shard it is
    daemon_lines = [r for r in sup.lines if r["logger"].startswith("actseg.daemon")]
    assert daemon_lines and all(r["shard"] in (0, 1, 2) for r in daemon_lines)


def _collect_until_closed(sub: Subscriber, msgs: list, timeout: float = 30) -> None:
    while not (msgs and isinstance(msgs[-1], StreamClosed)):
        m = sub.recv(timeout=timeout)
        assert m is not None, "the stream did not close"
        msgs.append(m)


@pytest.mark.timeout(150)
def test_kill_9_of_one_shard_restarts_it_and_its_stream_ends_as_if_uninterrupted(tmp_path):
    T, kill_at = 1200, 600
    cfg = {**QUICK, **FIXED_MODEL, "checkpoint": {"every_frames": 100, "every_seconds": 0.25}}
    sup = Supervisor(tmp_path, 2, cfg)
    ctx = quick_reconnect_context()             # subscribers back within 10 ms of the restart
    rigs, subs = [], []
    try:
        sup.start()
        ready = sup.wait_ready()
        shards = sup.shards
        victim, bystander = stream_on(shards, 1, "victim"), stream_on(shards, 0, "bystander")
        X = {victim: motion(T, dims=DIMS, seed=3, pieces=4), bystander: motion(T, dims=DIMS, seed=4, pieces=4)}
        msgs = {victim: [], bystander: []}
        sub = {s: Subscriber(shards[shards.shard_for(s)].publish, [s], context=ctx, report_gaps=True)
               for s in (victim, bystander)}
        subs += sub.values()
        assert all(s.wait_ready(10) for s in subs)
        rig = {s: RigPublisher(shards[shards.shard_for(s)].ingest, context=ctx, timeout=30) for s in X}
        rigs += rig.values()
        for s in X:
            rig[s].open(s, DIMS, DT, lag=LAG, max_hypotheses=R)

        def send(s, lo, hi):
            for i in range(lo, hi, 10):
                rig[s].send_batch(s, X[s][i:i + 10], np.arange(i, i + 10) * DT)

        def receive(s, until_frame):
            while max(updates_by_frame(msgs[s]), default=-1) < until_frame:
                m = sub[s].recv(timeout=10)
                assert m is not None, f"no updates of {s}"
                msgs[s].append(m)

        for s in X:
            send(s, 0, kill_at)
        receive(victim, kill_at - 1 - LAG)
        time.sleep(0.6)                           # a timed checkpoint (every 0.25 s) holds most of it
        os.kill(ready["pids"][1], signal.SIGKILL)
        send(bystander, kill_at, T)               # the other shard goes on meanwhile
        crash = sup.wait_for(lambda r: r.get("msg", "").startswith("shard crashed"), 10, "crash line")
        assert crash["shard"] == 1 and crash["exit"] == "killed by SIGKILL" and crash["restart_in_s"] == 0.5
        back = sup.wait_for(lambda r: r.get("msg") == "ready" and r.get("shard") == 1 and r["pid"] != ready["pids"][1],
                            60, "the restarted shard's ready line")
        assert back["restored_streams"] == [victim]
        sub[victim].ready, deadline = False, time.monotonic() + 10
        while not sub[victim].ready:              # subscribed to the restarted daemon (a heartbeat from it)
            assert time.monotonic() < deadline
            m = sub[victim].recv(timeout=0.1)
            if m is not None:
                msgs[victim].append(m)
        send(victim, kill_at, T)                  # the rig re-sends what the checkpoint lacks, then the rest
        closed = {s: rig[s].close_stream(s, timeout=60) for s in X}
        for s in X:
            _collect_until_closed(sub[s], msgs[s])
        assert sup.stop() == 0
    finally:
        for r in rigs:
            r.close()
        for s in subs:
            s.close()
        ctx.term()
        sup.kill()
    restored = next(r for r in sup.lines if r.get("msg") == "stream restored from its checkpoint")
    assert restored["shard"] == 1 and restored["stream"] == victim and 0 < restored["next_counter"] <= kill_at
    for s in X:
        assert closed[s].frames == T
        Q = OnlineSegmenter(GaussWishartPoly(dims=DIMS, order=3, dt=DT), lag=LAG, max_hypotheses=R).run(X[s])
        got = updates_by_frame(msgs[s])
        assert sorted(got) == list(range(T)) and [got[t] for t in range(T)] == Q[:, LAG].tolist()   # bit for bit
        assert not [m for m in msgs[s] if isinstance(m, SequenceGap)]
    # the bystander's shard never restarted
    assert [r["shard"] for r in sup.lines if r.get("msg") == "shard started" and r["start"] > 1] == [1]


@pytest.mark.timeout(120)
def test_a_shard_that_cannot_bind_ends_the_supervisor_after_max_restarts(tmp_path):
    cfg = {**QUICK, "shards": {"max_restarts": 1, "restart_window": 60.0}}
    sup = Supervisor(tmp_path, 2, cfg)
    port = sup.base + 10                         # shard 1's ingest
    blocker = socket.socket()
    killed = False
    try:
        sup.start()
        started = sup.wait_for(lambda r: r.get("msg") == "shard started" and r["shard"] == 1, 60, "shard 1 started")
        # take the port once the supervisor's own check of it is past (the shard binds it only after its imports);
        # should the shard have bound it first, kill it: its restarts then meet the port taken
        while True:
            try:
                blocker.bind(("127.0.0.1", port))
                break
            except OSError:
                if not killed and sup.proc.poll() is None:
                    os.kill(started["pid"], signal.SIGKILL)
                    killed = True
                time.sleep(0.01)
        blocker.listen(1)
        code = sup.proc.wait(60)
    finally:
        blocker.close()
        sup.kill()
    assert code == 1
    crashes = [r for r in sup.lines if r.get("msg", "").startswith("shard crashed")]
    assert [(r["shard"], r["restart_in_s"]) for r in crashes] == [(1, 0.5)]
    assert [r["exit"] for r in crashes] == ["killed by SIGKILL" if killed else "exit status 1"]
    # each start that met the port said so in one line of its own, with the address and the shard
    refused = [r for r in sup.lines if r.get("socket") == "ingest" and r.get("address") == f"tcp://127.0.0.1:{port}"]
    assert len(refused) == 2 - killed and all(r["shard"] == 1 and "already in use" in r["msg"] for r in refused)
    (gave_up,) = [r for r in sup.lines if "giving up" in r.get("msg", "")]
    assert gave_up["level"] == "critical" and gave_up["shard"] == 1 and gave_up["exit"] == "exit status 1"
    assert gave_up["msg"].startswith("shard 1 crashed 2 times within 60 s")
    # the healthy shard was stopped (SIGTERM, perhaps before it had finished starting), not left behind
    (other,) = [r for r in sup.lines if r.get("msg") == "shard stopped"]
    assert other["shard"] == 0 and other["exit"] in ("exit status 0", "killed by SIGTERM")
    assert not alive(next(r["pid"] for r in sup.lines if r.get("msg") == "shard started" and r["shard"] == 0))
    assert sup.lines[-1]["msg"] == "shards stopped" and sup.lines[-1]["exit"] == 1


def test_a_port_in_use_at_start_is_said_at_once_before_any_shard_starts(tmp_path):
    sup = Supervisor(tmp_path, 3, QUICK)
    with socket.socket() as blocker:
        blocker.bind(("127.0.0.1", sup.base + 21))       # shard 2's publish port
        blocker.listen(1)
        sup.start()
        code = sup.proc.wait(30)
    time.sleep(0.1)
    assert code == 1
    (line,) = sup.lines
    assert line["address"] == f"tcp://127.0.0.1:{sup.base + 21}" and line["socket"] == "publish"
    assert line["shard"] == 2
    assert "already in use" in line["msg"]


def test_endpoints_without_a_port_to_shift_are_a_configuration_error(tmp_path):
    out = subprocess.run([*CLI, "serve", "--shards", "2", "--ingest", "ipc:///tmp/x.sock", "--metrics-port", "0"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    (line,) = [json.loads(x) for x in out.stderr.splitlines()]
    assert line["msg"] == "invalid configuration" and "tcp://HOST:PORT" in line["error"]


def test_print_shard_set_prints_what_clients_take(tmp_path):
    out = subprocess.run([*CLI, "serve", "--shards", "4", "--ingest", "tcp://10.0.0.5:7000", "--publish",
                          "tcp://10.0.0.5:7001", "--control", "tcp://10.0.0.5:7002", "--print-shard-set"],
                         capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout == "tcp://10.0.0.5:7000,tcp://10.0.0.5:7010,tcp://10.0.0.5:7020,tcp://10.0.0.5:7030\n"
    assert ShardSet.parse(out.stdout.strip()) == ShardSet.on_one_host(4, "10.0.0.5", 7000)
