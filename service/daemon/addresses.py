"""The addresses the daemon listens on, checked before its slow start-up, and the one-line error when one is
taken.

`check_addresses(config)` runs first thing in `Daemon.serve()`: it binds and releases each configured address
(ingest, publish and control with a throwaway ZeroMQ socket, the metrics port with a plain TCP socket set up as
the metrics HTTP server sets up its own), so that a port already in use (a second daemon always collides on the
metrics port 9108) is reported in well under a second, before the engine kernels are compiled and checkpoints
restored. The real binds raise the same `StartupError` should the address be taken in between.

Only tcp:// endpoints are probed: binding an ipc:// path would unlink the socket file of a daemon serving it.
"""
from __future__ import annotations

import errno
import socket

import zmq

# what sets each address: (command-line flag, config key)
SETTINGS = {"ingest": ("--ingest", "ingest"), "publish": ("--publish", "publish"),
            "control": ("--control", "control"), "metrics": ("--metrics-port", "metrics_port")}


class StartupError(RuntimeError):
    """The daemon cannot start. str() is one line for a person: the address, why, and the flag or config key
    that moves it; ``fields`` the same as data (socket, address, flag, config_key) for a JSON log line."""

    def __init__(self, text: str, **fields):
        super().__init__(text)
        self.fields = fields


def _reason(exc: BaseException) -> str:
    code = getattr(exc, "errno", None)
    if code == errno.EADDRINUSE:
        return "the address is already in use (another actseg serve, or another program, listens there)"
    if code == errno.EACCES:
        return "permission denied (ports below 1024 need privileges)"
    if code == errno.EADDRNOTAVAIL:
        return "the address is not one of this machine's"
    text = getattr(exc, "strerror", None) or str(exc)
    return text[0].lower() + text[1:] if text else type(exc).__name__


def bind_error(name: str, address: str, exc: BaseException) -> StartupError:
    """The StartupError for a failed bind of the `name` socket ("ingest", "publish", "control", "metrics")."""
    flag, key = SETTINGS[name]
    if name == "metrics":
        how = (f"choose another port with {flag} N or the config key `{key}` (0 turns the metrics endpoint off; "
               f"--metrics-bind / `metrics_bind` sets the interface)")
    else:
        how = f"choose another endpoint with {flag} or the config key `{key}`"
    return StartupError(f"cannot listen on {address} ({name}): {_reason(exc)}; {how}", socket=name,
                        address=address, flag=flag.split()[0], config_key=key, errno=getattr(exc, "errno", None))


def _probe_zmq(endpoint: str) -> None:

    ctx = zmq.Context()
    try:
        sock = ctx.socket(zmq.ROUTER)
        sock.setsockopt(zmq.LINGER, 0)
        try:
            sock.bind(endpoint)
        finally:
            sock.close(linger=0)
    finally:
        ctx.term()


def _probe_tcp(host: str, port: int) -> None:
    infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    family, kind, proto, _name, address = infos[0]
    with socket.socket(family, kind, proto) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)   # as http.server's HTTPServer does
        sock.bind(address)
        sock.listen(1)


def check_addresses(config) -> None:
    """Raise StartupError for the first configured address that cannot be bound now (see the module doc)."""

    for name in ("ingest", "publish", "control"):
        endpoint = getattr(config, name)
        if not endpoint.startswith("tcp://"):
            continue
        try:
            _probe_zmq(endpoint)
        except zmq.ZMQError as exc:
            raise bind_error(name, endpoint, exc) from None
    if config.metrics_port:
        try:
            _probe_tcp(config.metrics_bind, config.metrics_port)
        except OSError as exc:
            raise bind_error("metrics", f"{config.metrics_bind}:{config.metrics_port}", exc) from None
