"""What several test modules share that is not a fixture: the repository's paths, the CLI as a subprocess, the
synthetic motion the daemon tests stream, `actseg watch` started as a recorder of one stream, free ports for a
shard set on loopback, and a ZeroMQ context whose subscribers find a restarted daemon at once."""
from __future__ import annotations

import json
import random
import socket
import subprocess
import sys
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import zmq

from actseg.protocol import Update
from actseg.protocol.shards import ShardSet

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
DATA = TESTS / "data"                  # committed test recordings and labels (tests/data/README.md)
VECTORS = REPO / "protocol" / "vectors"
CLI = [sys.executable, "-m", "actseg.client.cli"]


def motion(T: int, dims: int = 3, seed: int = 0, pieces: int = 2) -> np.ndarray:
    """A random walk of small steps (scale 0.02) in `dims` channels, shifted by a random offset at every multiple
    of T // pieces: `pieces` segments with clear boundaries between them (more when T // pieces does not divide T)."""
    rng = np.random.default_rng(seed)
    X = np.cumsum(rng.normal(scale=0.02, size=(T, dims)), axis=0)
    for b in range(T // pieces, T, T // pieces):
        X[b:] += rng.normal(size=dims)
    return X


def start_watch(daemon, stream: str, out: Path) -> subprocess.Popen:
    """`actseg watch --jsonl out` on one stream until it closes, returned once it has subscribed (a daemon heartbeat
    arrived), so nothing published afterwards is missed."""
    proc = subprocess.Popen([*CLI, "watch", "--from", daemon.publish, "--stream", stream, "--jsonl", str(out),
                             "--until-closed", "--idle-timeout", "60"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    assert "subscribed" in line, line
    return proc


def finish(proc: subprocess.Popen, timeout: float = 60) -> str:
    """Wait for a CLI subprocess, require exit status 0, return its stderr."""
    _out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err
    return err


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def without_incarnation(rows: list[dict]) -> list[dict]:
    """JSON lines but for their incarnation, the one field in which two openings of a stream differ; every line
    of one file has the same one."""
    assert len({r["incarnation"] for r in rows}) == 1
    return [{k: v for k, v in r.items() if k != "incarnation"} for r in rows]


def _ephemeral_ports_start() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768                       # Linux's default


def free_shard_set(count: int, stride: int = 10, tries: int = 100) -> ShardSet:
    """`ShardSet.on_one_host(count)` (the layout of `actseg serve --shards N`) on ports free right now, each bound
    once to check. The base is drawn below the ephemeral range, where neither free_port() nor the source port of
    an outgoing connection lands, so no other test takes a port while its shard is down for a restart."""
    top = _ephemeral_ports_start() - stride * count
    for _ in range(tries):
        base = random.randrange(10_000, top)
        ports = [base + stride * i + k for i in range(count) for k in range(3)]
        try:
            with ExitStack() as held:
                for port in ports:
                    sock = held.enter_context(socket.socket())
                    sock.bind(("127.0.0.1", port))
        except OSError:
            continue
        return ShardSet.on_one_host(count, "127.0.0.1", base, stride)
    raise RuntimeError(f"no {count} free port triples {stride} apart on 127.0.0.1 in {tries} tries")


def quick_reconnect_context() -> zmq.Context:
    """Subscribers reconnect every 10 ms (default 100): after a restart the subscription is back before the
    re-sent frames are published again."""
    ctx = zmq.Context()
    ctx.setsockopt(zmq.RECONNECT_IVL, 10)
    return ctx


def updates_by_frame(msgs) -> dict[int, float]:
    """q_t(D) of the update messages by input frame; a frame published twice (re-processed after a restart) must
    carry the same number."""
    got = {}
    for m in msgs:
        if isinstance(m, Update):
            for i, v in enumerate(m.p.tolist()):
                f = m.frame + i * m.step
                assert got.setdefault(f, v) == v, f"frame {f} changed after the restart"
    return got
