"""sd_notify without libsystemd: datagrams to the unix socket systemd names in $NOTIFY_SOCKET.

READY=1 once the sockets are bound (and streams restored), WATCHDOG=1 from the event loop every
WATCHDOG_USEC/2 (so a blocked loop stops pinging and systemd restarts the daemon), STOPPING=1 when the drain
starts. Without NOTIFY_SOCKET every call is a no-op. An '@' prefix is the abstract socket namespace.
"""
from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger("actseg.daemon.sdnotify")


class SystemdNotifier:
    def __init__(self, environ=None):
        env = os.environ if environ is None else environ
        path = env.get("NOTIFY_SOCKET") or None
        self.address = ("\0" + path[1:]) if path and path.startswith("@") else path
        self._sock = None
        self._warned = False
        usec = env.get("WATCHDOG_USEC")
        pid = env.get("WATCHDOG_PID")
        try:
            usec_value = int(usec) if usec else 0
            for_us = not pid or int(pid) == os.getpid()
        except ValueError:
            usec_value, for_us = 0, False
        # systemd recommends pinging at half the timeout
        self.watchdog_interval = usec_value / 2e6 if usec_value > 0 and for_us else None

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, state: str) -> bool:
        if self.address is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto(state.encode(), self.address)
            return True
        except OSError as exc:
            if not self._warned:   # once: a missing notify socket must not flood the log every watchdog tick
                log.warning("sd_notify failed", extra={"state": state, "error": str(exc)})
                self._warned = True
            return False

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
