"""`actseg serve --shards N`: N daemons on one host, each a child process `actseg serve --shard-index I` with its
own ports and state directory (shard_layout.py), under one supervisor.

    start   every child at once; when each has sent READY=1 the supervisor logs one "shards ready" line with
            the shard set's text (what rigs and subscribers take as --shards) and sends its own READY=1
    crash   a child that exits unasked is started again after a backoff that doubles with each of its crashes
            within [shards] restart_window (BACKOFF_FIRST .. BACKOFF_MAX); it restores its streams from its
            state directory and their rigs re-send what was not durably acknowledged. The crash after
            max_restarts restarts within the window stops the other shards and ends the supervisor with exit
            status 1: a shard that keeps failing (a port taken, a full disk) needs a person, and under systemd
            the unit's own restart policy takes over.
    hang    under a systemd watchdog (WATCHDOG_USEC) every child gets the same watchdog from the supervisor; a
            ready child that stays silent for a whole period is killed and restarted as a crash.
    stop    SIGTERM or SIGINT: every child gets SIGTERM, drains, writes its final checkpoint and exits. The
            supervisor exits 0 when all exited 0; 1 when one did not, or had to be killed after
            [shutdown] drain_timeout + STOP_MARGIN. SIGHUP (re-read the Curve allow-list) goes to every child.

A child speaks sd_notify to the supervisor as it would to systemd: its NOTIFY_SOCKET is a datagram socket of its
own in the abstract namespace, so the supervisor knows which child said what without asking the kernel for the
sender. The children write to the supervisor's stderr; every line of theirs carries its "shard", and the
supervisor's own lines about one shard do too. Each child has a process group of its own, so that a terminal's
Ctrl-C reaches the supervisor alone and every stop goes through it (a child still importing when it gets SIGINT
would die of a traceback; SIGTERM ends it quietly). A child dies with the supervisor (PR_SET_PDEATHSIG: SIGTERM,
so it still writes its final checkpoint) even when the supervisor is killed with SIGKILL.
"""
from __future__ import annotations

import ctypes
import errno
import logging
import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from actseg.service.daemon.addresses import StartupError, check_addresses
from actseg.service.daemon.checkpoints import SUFFIX, check_directory_free
from actseg.service.daemon.config import DaemonConfig
from actseg.service.daemon.sdnotify import SystemdNotifier
from actseg.service.daemon.shard_layout import shard_config, shard_set

log = logging.getLogger("actseg.shards")
# "shards ready" (with the shard set) and "shards stopped" are logged whatever the level: operators paste the
# shard set from that line, and tests read it.
lifecycle = logging.getLogger("actseg.shards.lifecycle")
lifecycle.setLevel(logging.INFO)

BACKOFF_FIRST = 0.5      # seconds before the first restart: a crash that is a one-off costs little
BACKOFF_MAX = 30.0       # the backoff doubles per crash in the window up to this
STOP_MARGIN = 15.0       # beyond drain_timeout: a child's final checkpoint (server.py allows 5 s) and its exit
TICK = 1.0               # the longest the loop sleeps (watchdog checks); signals and exits wake it at once

PR_SET_PDEATHSIG = 1
_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the supervisor dies (even by SIGKILL)."""
    if _LIBC is not None:
        _LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def describe_exit(returncode: int) -> str:
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exit status {returncode}"


class CrashWindow:
    """One shard's crashes within the last `window` seconds, and what the next one means."""

    def __init__(self, max_restarts: int, window: float):
        self.max_restarts, self.window = max_restarts, window
        self.times: deque[float] = deque()

    def crash(self, now: float) -> float | None:
        """Count a crash at `now`: the seconds to wait before the restart, or None when the shard has had its
        max_restarts restarts within the window already."""
        self.times.append(now)
        while now - self.times[0] > self.window:
            self.times.popleft()
        n = len(self.times)
        if n > self.max_restarts:
            return None
        return min(BACKOFF_MAX, BACKOFF_FIRST * 2.0 ** (n - 1))


@dataclass
class Child:
    index: int
    config: DaemonConfig
    crashes: CrashWindow
    notify: socket.socket
    address: str                     # its NOTIFY_SOCKET ("@" + the abstract name)
    proc: subprocess.Popen | None = None
    ready: bool = False
    restart_at: float | None = None  # set while it waits out its backoff
    last_ping: float = 0.0
    starts: int = 0
    exit_codes: list = field(default_factory=list)


def _notify_socket(index: int) -> tuple[socket.socket, str]:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK)
    sock.bind(f"\0actseg-shard-{os.getpid()}-{index}-{os.urandom(4).hex()}")
    name = sock.getsockname()
    name = name.decode() if isinstance(name, bytes) else name
    return sock, "@" + name[1:]


class ShardSupervisor:
    """Runs `command(i)` for each shard i of config.shards.count (see the module doc); `run()` returns the exit
    status."""

    def __init__(self, config: DaemonConfig, command: Callable[[int], list[str]], environ=None):
        self.config = config
        self.count = config.shards.count
        self.command = command
        self.environ = dict(os.environ if environ is None else environ)
        self.notifier = SystemdNotifier(self.environ)
        self.shard_set = shard_set(config, self.count)
        interval = self.notifier.watchdog_interval
        # the children's watchdog: the period systemd gives the supervisor (it pings at half of it)
        self.child_watchdog = 2 * interval if interval else None
        self.children: list[Child] = []
        for i in range(self.count):
            sock, address = _notify_socket(i)
            self.children.append(Child(i, shard_config(config, i, self.count),
                                       CrashWindow(config.shards.max_restarts, config.shards.restart_window),
                                       sock, address))
        self.all_ready = False
        self.stopping = False
        self.stop_deadline = None
        self.failed = False              # gave up on a shard, or a child did not stop cleanly
        self.next_ping = 0.0

    # ------------------------------------------------------------------------------------------ start
    def preflight(self) -> None:
        """Before any child starts: every shard's state directory free and every address bindable, or a
        StartupError naming the one that is not (a port in use is said at once, not after a crash loop)."""
        for child in self.children:
            try:
                if child.config.state_dir:
                    check_directory_free(child.config.state_dir)
                check_addresses(child.config)
            except StartupError as exc:
                exc.fields["shard"] = child.index
                raise
        root = self.config.state_dir
        if root and any(Path(root).glob(f"*{SUFFIX}")):
            log.warning("the state directory holds a single daemon's checkpoints, which no shard restores (each "
                        "shard keeps its own in STATE_DIR/shard-I): run `actseg serve` without --shards until "
                        "those streams have closed, or let them start afresh", extra={"state_dir": root})

    def _start(self, child: Child, now: float) -> None:
        self._drain_notify(child)              # what an earlier run of it said is not about this one
        env = dict(self.environ, NOTIFY_SOCKET=child.address)
        env.pop("WATCHDOG_PID", None)          # systemd's names the supervisor; a child watches itself
        if self.child_watchdog:
            env["WATCHDOG_USEC"] = str(int(self.child_watchdog * 1e6))
        else:
            env.pop("WATCHDOG_USEC", None)
        child.ready, child.restart_at, child.last_ping = False, None, now
        child.starts += 1
        argv = self.command(child.index)
        try:
            child.proc = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, process_group=0,
                                          preexec_fn=_die_with_parent)
        except OSError as exc:
            log.error("shard could not be started", extra={"shard": child.index, "argv": argv,
                                                           "error": f"{type(exc).__name__}: {exc}"})
            child.proc = None
            self._crashed(child, now, f"not started ({exc.strerror or exc})")
            return
        log.info("shard started", extra={"shard": child.index, "pid": child.proc.pid, "start": child.starts,
                                         "ingest": child.config.ingest, "state_dir": child.config.state_dir})

    # ------------------------------------------------------------------------------------------ serve
    def run(self) -> int:
        try:
            self.preflight()
        except BaseException:
            self.close()
            raise
        wake_r, wake_w = socket.socketpair()
        wake_r.setblocking(False)
        wake_w.setblocking(False)
        signals = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGCHLD)
        # Python handlers that do nothing: the C handler writes each signal's number to the wakeup socket, and
        # the loop acts on it there, never inside a handler
        previous = {sig: signal.signal(sig, lambda *_: None) for sig in signals}
        old_wakeup = signal.set_wakeup_fd(wake_w.fileno(), warn_on_full_buffer=False)
        selector = selectors.DefaultSelector()
        selector.register(wake_r, selectors.EVENT_READ, None)
        for child in self.children:
            selector.register(child.notify, selectors.EVENT_READ, child)
        log.info("starting shards", extra={"count": self.count, "shards": self.shard_set.to_text(),
                                           "state_dir": self.config.state_dir})
        try:
            now = time.monotonic()
            for child in self.children:
                self._start(child, now)
            return self._loop(selector, wake_r)
        finally:
            self._end_children()              # only finds any after an unforeseen error
            signal.set_wakeup_fd(old_wakeup)
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            selector.close()
            wake_r.close()
            wake_w.close()
            self.close()

    def _end_children(self) -> None:
        """SIGTERM to every child still running (their final checkpoints), SIGKILL to those still there after
        drain_timeout + STOP_MARGIN."""
        running = [c.proc for c in self.children if c.proc is not None and c.proc.poll() is None]
        for proc in running:
            proc.terminate()
        deadline = time.monotonic() + self.config.shutdown.drain_timeout + STOP_MARGIN
        for proc in running:
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def close(self) -> None:
        """The children's notify sockets and the one to systemd (run() closes them when it returns)."""
        for child in self.children:
            child.notify.close()
        self.notifier.close()

    def _loop(self, selector, wake_r) -> int:
        while True:
            now = time.monotonic()
            for key, _events in selector.select(self._timeout(now)):
                if key.data is None:
                    self._signals(wake_r)
                else:
                    self._read_notify(key.data)
            now = time.monotonic()
            self._reap(now)
            if self.stopping:
                if all(c.proc is None for c in self.children):
                    return self._stopped()
                if now >= self.stop_deadline:
                    self._kill_stragglers()
                continue
            for child in self.children:
                if child.restart_at is not None and now >= child.restart_at:
                    self._start(child, now)
            self._watchdogs(now)

    def _timeout(self, now: float) -> float:
        due = [now + TICK]
        if self.stopping:
            due.append(self.stop_deadline)
        else:
            due += [c.restart_at for c in self.children if c.restart_at is not None]
            if self.notifier.watchdog_interval:
                due.append(self.next_ping)
        return max(0.0, min(due) - now)

    def _signals(self, wake_r) -> None:
        try:
            data = wake_r.recv(4096)
        except BlockingIOError:
            return
        for number in data:
            if number in (signal.SIGTERM, signal.SIGINT):
                self.stop(signal.Signals(number))
            elif number == signal.SIGHUP:
                for child in self.children:
                    if child.proc is not None:
                        child.proc.send_signal(signal.SIGHUP)

    def _read_notify(self, child: Child) -> None:
        while True:
            try:
                datagram = child.notify.recv(4096)
            except (BlockingIOError, InterruptedError):
                return
            if child.proc is None:
                continue
            now = time.monotonic()
            lines = datagram.decode(errors="replace").splitlines()
            if "READY=1" in lines and not child.ready:
                child.ready, child.last_ping = True, now
                self._shard_ready(child)
            if "WATCHDOG=1" in lines:
                child.last_ping = now

    def _drain_notify(self, child: Child) -> None:
        while True:
            try:
                child.notify.recv(4096)
            except (BlockingIOError, InterruptedError):
                return

    def _shard_ready(self, child: Child) -> None:
        log.info("shard ready", extra={"shard": child.index, "pid": child.proc.pid, "start": child.starts})
        if not all(c.ready for c in self.children):
            return
        if not self.all_ready:
            self.all_ready = True
            text = self.shard_set.to_text()
            lifecycle.info("shards ready", extra={
                "shards": text, "count": self.count, "pids": [c.proc.pid for c in self.children],
                "metrics_ports": [c.config.metrics_port for c in self.children],
                "state_dirs": [c.config.state_dir for c in self.children]})
            self.notifier.ready(f"{self.count} shards: {text}")
        else:
            self.notifier.status(f"{self.count} shards, all ready")

    # ------------------------------------------------------------------------------------------ crashes
    def _reap(self, now: float) -> None:
        for child in self.children:
            if child.proc is None:
                continue
            code = child.proc.poll()
            if code is None:
                continue
            pid, child.proc, child.ready = child.proc.pid, None, False
            child.exit_codes.append(code)
            if self.stopping:
                clean = code == 0 or code in (-signal.SIGTERM, -signal.SIGINT)   # stopped before it had started
                self.failed |= not clean
                (log.info if clean else log.error)("shard stopped", extra={"shard": child.index, "pid": pid,
                                                                           "exit": describe_exit(code)})
                continue
            self._crashed(child, now, describe_exit(code), pid)

    def _crashed(self, child: Child, now: float, how: str, pid: int | None = None) -> None:
        delay = child.crashes.crash(now)
        window = self.config.shards.restart_window
        if delay is None:
            log.critical(f"shard {child.index} crashed {len(child.crashes.times)} times within {window:g} s: "
                         "giving up, stopping the other shards",
                         extra={"shard": child.index, "pid": pid, "exit": how,
                                "max_restarts": self.config.shards.max_restarts, "restart_window_s": window})
            self.failed = True
            self.stop(None)
            return
        log.error("shard crashed; restarting it from its checkpoints",
                  extra={"shard": child.index, "pid": pid, "exit": how, "restart_in_s": delay,
                         "crashes_in_window": len(child.crashes.times)})
        child.restart_at = now + delay
        self.notifier.status(f"shard {child.index} restarting in {delay:g} s ({how})")

    def _watchdogs(self, now: float) -> None:
        if self.notifier.watchdog_interval and now >= self.next_ping:
            self.notifier.watchdog()
            self.next_ping = now + self.notifier.watchdog_interval
        if not self.child_watchdog:
            return
        for child in self.children:
            if child.ready and child.proc is not None and now - child.last_ping > self.child_watchdog:
                log.error("shard stopped pinging its watchdog: killing it", extra={
                    "shard": child.index, "pid": child.proc.pid, "silent_s": round(now - child.last_ping, 1)})
                child.ready = False             # killed once; the exit is reaped as a crash
                child.proc.kill()

    # ------------------------------------------------------------------------------------------ stop
    def stop(self, sig: signal.Signals | None) -> None:
        """SIGTERM to every running child (for the SIGTERM or SIGINT received, or `sig` None: giving up);
        restarts due are cancelled."""
        first = not self.stopping
        if first:
            self.stopping = True
            self.stop_deadline = time.monotonic() + self.config.shutdown.drain_timeout + STOP_MARGIN
            self.notifier.stopping()
            log.info("stopping shards", extra={"signal": sig.name if sig else None})
        for child in self.children:
            child.restart_at = None
            if child.proc is not None:
                try:
                    child.proc.send_signal(signal.SIGTERM)
                except OSError as exc:           # exited in between: reaped next
                    if exc.errno != errno.ESRCH:
                        raise

    def _kill_stragglers(self) -> None:
        for child in self.children:
            if child.proc is not None:
                log.error("shard did not stop in time: killed", extra={
                    "shard": child.index, "pid": child.proc.pid,
                    "waited_s": self.config.shutdown.drain_timeout + STOP_MARGIN})
                child.proc.kill()
                child.proc.wait()
                child.proc = None
                self.failed = True

    def _stopped(self) -> int:
        code = 1 if self.failed else 0
        lifecycle.info("shards stopped", extra={"exit": code, "restarts": [c.starts - 1 for c in self.children]})
        return code
