"""Start `actseg serve` as a child process on loopback and learn its endpoints (tests, benchmarks, demos).

    with DaemonProcess(config={"limits": {"max_streams": 8}}) as d:
        rig = RigPublisher(d.ingest) ...

Endpoints default to tcp://127.0.0.1:* (the OS picks free ports); the daemon's "ready" JSON log line names
them. Its stderr (JSON lines) is collected in `lines`. `stop()` sends SIGTERM and returns the exit status.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from urllib.request import urlopen


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)


def write_toml(config: dict, path: Path) -> None:
    top = [f"{k} = {_toml_value(v)}" for k, v in config.items() if not isinstance(v, dict)]
    tables = [f"[{k}]\n" + "\n".join(f"{kk} = {_toml_value(vv)}" for kk, vv in v.items())
              for k, v in config.items() if isinstance(v, dict)]
    path.write_text("\n".join(top + tables) + "\n")


class DaemonProcess:
    def __init__(self, config: dict | None = None, args: list[str] = (), env: dict | None = None,
                 metrics: bool = True, start_timeout: float = 120.0, python: str = sys.executable,
                 preexec=None):
        self.config, self.args, self.start_timeout = config or {}, list(args), start_timeout
        self.env = dict(os.environ, **(env or {}))
        self.env.setdefault("OMP_NUM_THREADS", "1")
        self.metrics_port = free_port() if metrics else 0
        self.python = python
        self.preexec = preexec       # run in the child before exec (tests: resource limits)
        self.lines: list[str] = []
        self.proc = None
        self.ready = None
        self._tmp = None

    def start(self) -> "DaemonProcess":
        self._tmp = tempfile.TemporaryDirectory(prefix="actseg-daemon-")
        cfg_path = Path(self._tmp.name) / "actseg.toml"
        write_toml(self.config, cfg_path)
        argv = [self.python, "-m", "actseg.client.cli", "serve", "--config", str(cfg_path),
                "--metrics-port", str(self.metrics_port)]
        for flag in ("ingest", "publish", "control"):
            if flag not in self.config and f"--{flag}" not in self.args:
                argv += [f"--{flag}", "tcp://127.0.0.1:*"]
        argv += self.args
        self.proc = subprocess.Popen(argv, env=self.env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True, preexec_fn=self.preexec)
        got_ready = threading.Event()

        def pump():
            for line in self.proc.stderr:
                self.lines.append(line.rstrip("\n"))
                if self.ready is None:
                    try:
                        rec = json.loads(line)
                    except ValueError:
                        continue
                    if rec.get("msg") == "ready":
                        self.ready = rec
                        got_ready.set()
            got_ready.set()

        threading.Thread(target=pump, daemon=True).start()
        got_ready.wait(self.start_timeout)
        if self.ready is None:
            self.kill()
            raise RuntimeError("actseg serve did not become ready:\n" + "\n".join(self.lines[-30:]))
        return self

    @property
    def ingest(self) -> str:
        return self.ready["ingest"]

    @property
    def publish(self) -> str:
        return self.ready["publish"]

    @property
    def control(self) -> str:
        return self.ready["control"]

    @property
    def pid(self) -> int:
        return self.proc.pid

    def metrics_text(self) -> str:
        with urlopen(f"http://127.0.0.1:{self.metrics_port}/metrics", timeout=5) as r:
            return r.read().decode()

    def metric(self, name: str, labels: str = "") -> float:
        """The value of one sample, e.g. metric("actseg_decode_errors_total", 'code="MALFORMED"'); 0 if absent."""
        want = f"{name}{{{labels}}}" if labels else name
        for line in self.metrics_text().splitlines():
            if line.startswith(want + " "):
                return float(line.split()[-1])
        return 0.0

    def logs(self) -> list[dict]:
        return [json.loads(line) for line in list(self.lines) if line.strip()]

    def stop(self, timeout: float = 30.0) -> int:
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            code = self.proc.wait()
        time.sleep(0.05)   # let the stderr pump finish
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
        return code

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
