"""What several test modules share that is not a fixture: the repository's paths, the CLI as a subprocess, the
synthetic motion the daemon tests stream, and `actseg watch` started as a recorder of one stream."""
from __future__ import annotations

import json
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
