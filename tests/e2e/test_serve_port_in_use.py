"""Issue 18 item 9: `actseg serve` on an address already in use (ingest, publish, control or the metrics port a
second daemon always collides on) says so in one line naming the address and the flag / config key, with no
traceback, exits non-zero, and does it before the start-up's engine warm-up (real processes on 127.0.0.1).
In a terminal the line is the sentence itself; piped (a supervisor's log) it is a JSON log line carrying it."""
from __future__ import annotations

import asyncio
import json
import os
import pty
import resource
import subprocess
import sys
import time

import pytest

from actseg.client.daemon_process import free_port

# The child's own CPU time: the old path compiled the engine kernels first (about 20 s of CPU with an empty
# numba cache, which the child gets here) before it tried to bind. Wall time on a shared machine says little.
MAX_CPU_S = 8.0
DAEMON = {"config": {}}


@pytest.fixture(scope="module")
def first_daemon(daemon):
    """The daemon whose addresses a second one collides on (the conftest's, with the default configuration)."""
    return daemon


def _serve(tmp_path, tty=False, **taken):
    """Run a second `actseg serve` whose addresses are free except those in `taken`, stderr on a pipe or (tty)
    a pseudo-terminal; (rc, stderr, cpu s, wall s)."""
    argv = [sys.executable, "-m", "actseg.client.cli", "serve", "--state-dir", str(tmp_path / "state")]
    for name in ("ingest", "publish", "control"):
        argv += [f"--{name}", taken.get(name, f"tcp://127.0.0.1:{free_port()}")]
    argv += ["--metrics-port", str(taken.get("metrics", free_port()))]
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"), OMP_NUM_THREADS="1")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    if tty:
        master, slave = pty.openpty()
        proc = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=slave)
        os.close(slave)
        chunks = []
        while True:
            try:
                data = os.read(master, 4096)
            except OSError:                 # EIO: the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        os.close(master)
        returncode = proc.wait(300)
        stderr = b"".join(chunks).decode().replace("\r\n", "\n")
    else:
        done = subprocess.run(argv, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=300)
        returncode, stderr = done.returncode, done.stderr
    wall = time.monotonic() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return returncode, stderr, cpu, wall


@pytest.mark.timeout(600)
@pytest.mark.parametrize("name,flag,key", [("ingest", "--ingest", "ingest"), ("publish", "--publish", "publish"),
                                           ("control", "--control", "control"),
                                           ("metrics", "--metrics-port N", "metrics_port")])
def test_a_second_daemon_on_a_taken_address_says_which_in_one_line(first_daemon, tmp_path, name, flag, key):
    if name == "metrics":
        address, taken = f"127.0.0.1:{first_daemon.metrics_port}", first_daemon.metrics_port
    else:
        address = taken = getattr(first_daemon, name)
    rc, stderr, cpu, wall = _serve(tmp_path, tty=True, **{name: taken})
    assert rc == 1, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith(f"actseg serve: cannot listen on {address} ({name}): the address is already in use")
    assert f"{flag} or the config key `{key}`" in lines[0]
    assert "Traceback" not in stderr
    assert cpu < MAX_CPU_S, f"{cpu:.1f} s of CPU ({wall:.1f} s wall) before the error"
    # piped, as under systemd or a container runtime: the same sentence in one JSON log line
    rc, stderr, cpu, wall = _serve(tmp_path, **{name: taken})
    assert rc == 1, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    record = json.loads(lines[0])
    assert record["level"] == "error" and record["address"] == str(address) and record["config_key"] == key
    assert record["msg"].startswith(f"cannot listen on {address} ({name}): the address is already in use")
    assert cpu < MAX_CPU_S, f"{cpu:.1f} s of CPU ({wall:.1f} s wall) before the error"
    # the first daemon is untouched
    assert first_daemon.proc.poll() is None


def test_the_daemon_api_raises_the_same_error_before_warming_up(first_daemon):
    from actseg.service.daemon.addresses import StartupError
    from actseg.service.daemon.config import load_config
    from actseg.service.daemon.server import Daemon

    cfg = load_config(None, {"ingest": f"tcp://127.0.0.1:{free_port()}", "publish": first_daemon.publish,
                             "control": f"tcp://127.0.0.1:{free_port()}", "metrics_port": 0})
    daemon = Daemon(cfg)
    t0 = time.process_time()
    with pytest.raises(StartupError) as info:
        asyncio.run(daemon.serve())
    assert time.process_time() - t0 < 2.0
    daemon.pool.close()
    daemon.calibrations.close()
    assert str(info.value).startswith(f"cannot listen on {first_daemon.publish} (publish): the address is already "
                                      "in use")
    assert "--publish or the config key `publish`" in str(info.value)
