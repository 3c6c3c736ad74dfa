"""What several test modules share that is not a fixture: the repository's paths, the CLI as a subprocess, the
synthetic motion the daemon tests stream, `actseg watch` started as a recorder of one stream, and free ports laid
out as `serve --shards` lays its shards out."""
from __future__ import annotations

import json
import random
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np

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


def _port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_layout(count: int, metrics: bool) -> tuple[int, int]:
    """A base port whose shard ports (base + 10·i + 0..2) are all free, and a metrics base (0: off) whose
    count ports are."""
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(20000, 50000, 10)
        ports = [base + 10 * i + k for i in range(count) for k in range(3)]
        metrics_base = base + 10 * count + 5 if metrics else 0
        ports += [metrics_base + i for i in range(count)] if metrics else []
        if all(_port_free(p) for p in ports):
            return base, metrics_base
    raise RuntimeError("no free block of ports")
