"""CurveZMQ for the daemon's sockets: the server's key pair and an allow-list of client public keys.

    [curve]
    server_secret_key = "/etc/actseg/curve/server.key_secret"   # made by `actseg keys create server`
    allowed_clients_dir = "/etc/actseg/curve/clients"           # one <name>.key (public) per allowed client

With both set, ingest, publish and control are Curve servers: every connection is encrypted and authenticated,
and pyzmq's authenticator (a ZAP handler running in the daemon's event loop) admits only clients whose public
key is in the directory. Anything else fails the handshake: no message of an unknown client reaches the daemon.
The directory is read at start-up and again on SIGHUP (`reload()`), so a key can be added or revoked without a
restart (connections already admitted stay until they close). A `*.key` file that is not a certificate is
skipped and logged, at start-up and on reload: it never keeps a revoked key admitted.

Without a [curve] table the sockets stay plain (the default: loopback only).

Order matters: the authenticator must be running before the first socket binds. libzmq consults ZAP for Curve
only if a handler is registered, and without one it would admit every client that knows the server's public
key; `start()` is therefore called before `apply_server()`, and ZAP_ENFORCE_DOMAIN is set so that a missing
handler refuses instead.
"""
from __future__ import annotations

import logging
import os
import stat
from dataclasses import dataclass
from pathlib import Path

import zmq
import zmq.auth
from zmq.auth.asyncio import AsyncioAuthenticator

log = logging.getLogger("actseg.daemon.auth")
ZAP_DOMAIN = b"actseg"


class CurveConfigError(ValueError):
    """A key file or the allow-list directory is unusable; the message names the path."""


@dataclass(frozen=True)
class ServerKeys:
    public: bytes     # Z85, 40 bytes
    secret: bytes


def load_server_keys(secret_key_file: str | Path) -> ServerKeys:
    """The server's key pair from a `.key_secret` certificate (zmq.auth format; it holds both keys)."""
    path = Path(secret_key_file)
    try:
        public, secret = zmq.auth.load_certificate(path)
    except (OSError, ValueError) as exc:
        raise CurveConfigError(f"{path}: not a readable Curve certificate ({exc})") from None
    if secret is None:
        raise CurveConfigError(f"{path}: holds no secret key (use the .key_secret file, not the public .key)")
    mode = path.stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning("the server's secret key file is readable by others; chmod 600 it",
                    extra={"path": str(path), "mode": oct(stat.S_IMODE(mode))})
    return ServerKeys(public, secret)


def allowed_keys(directory: str | Path) -> list[bytes]:
    """The Z85 public keys of every readable `*.key` certificate in the directory (files that are not one are
    skipped: see read_allow_list)."""
    return read_allow_list(directory)[0]


def read_allow_list(directory: str | Path) -> tuple[list[bytes], list[str]]:
    """(keys, problems): the Z85 public keys of the directory's `*.key` certificates, and one line per file
    that is not a readable certificate. A bad file is skipped, never fatal: it must not keep the previous
    allow-list (with a revoked key) in force. Only a missing directory raises CurveConfigError."""
    path = Path(directory)
    if not path.is_dir():
        raise CurveConfigError(f"{path}: the allowed-clients directory does not exist")
    keys, problems = [], []
    for cert in sorted(path.glob("*.key")):
        try:
            public, _ = zmq.auth.load_certificate(cert)
        except (OSError, ValueError) as exc:
            problems.append(f"{cert}: not a Curve certificate ({exc})")
            continue
        if public is None or len(public) != 40:
            problems.append(f"{cert}: not a Curve certificate (no 40-character public key)")
            continue
        keys.append(public)
    return keys, problems


class CurveServer:
    """The daemon's Curve setup: an AsyncioAuthenticator on the daemon's context plus the server key pair."""

    def __init__(self, context: zmq.Context, secret_key_file: str | Path, allowed_clients_dir: str | Path):
        self.keys = load_server_keys(secret_key_file)
        self.directory = Path(allowed_clients_dir)
        self.allowed: frozenset = frozenset()
        self._read()                                     # checked now: a missing directory fails start-up
        self.context = context
        self.auth = None

    def _read(self) -> None:
        keys, problems = read_allow_list(self.directory)
        for problem in problems:
            log.error("allow-list file skipped", extra={"error": problem})
        self.allowed = frozenset(keys)

    def callback(self, domain: str, client_key: bytes) -> bool:
        """The ZAP handler's question for every Curve handshake: is this Z85 key allowed now?"""
        return client_key in self.allowed

    def start(self) -> None:
        """Start the ZAP handler (in the running event loop) before any socket binds."""
        # its denials are logged as JSON lines like the rest of the daemon's output
        self.auth = AsyncioAuthenticator(self.context, log=logging.getLogger("actseg.daemon.zap"))
        self.auth.start()
        # the handler asks callback() (the set read last), so a reload takes effect in one assignment
        self.auth.configure_curve_callback(domain=ZAP_DOMAIN.decode(), credentials_provider=self)
        log.info("curve authentication on", extra={"allowed_clients": len(self.allowed),
                                                   "directory": str(self.directory),
                                                   "server_public_key": self.keys.public.decode()})

    def reload(self) -> int:
        """Re-read the allow-list directory (SIGHUP); returns how many keys are allowed now. Files that are not
        certificates are skipped (each logged), so a revocation applies whatever else the directory holds; a
        directory that is gone keeps the previous list (logged)."""
        before = self.allowed
        try:
            self._read()
        except CurveConfigError as exc:
            log.error("allow-list not reloaded", extra={"error": str(exc)})
            return len(self.allowed)
        log.info("curve allow-list reloaded", extra={"allowed_clients": len(self.allowed),
                                                     "added": len(self.allowed - before),
                                                     "revoked": len(before - self.allowed)})
        return len(self.allowed)

    def apply_server(self, sock: zmq.Socket) -> None:
        """Make `sock` a Curve server (before bind)."""
        sock.setsockopt(zmq.ZAP_DOMAIN, ZAP_DOMAIN)
        try:   # a draft option in libzmq 4.3: where it exists, a missing ZAP handler refuses every client
            sock.setsockopt(zmq.ZAP_ENFORCE_DOMAIN, 1)
        except (AttributeError, zmq.ZMQError):
            pass
        sock.curve_secretkey = self.keys.secret
        sock.curve_publickey = self.keys.public
        sock.curve_server = True

    def stop(self) -> None:
        if self.auth is not None:
            self.auth.stop()
            self.auth = None


def curve_server_from_config(context, curve_cfg) -> CurveServer | None:
    """None when the [curve] table is absent or empty (plain sockets); both keys are needed otherwise."""
    secret, allowed = curve_cfg.server_secret_key, curve_cfg.allowed_clients_dir
    if not secret and not allowed:
        return None
    if not secret or not allowed:
        raise CurveConfigError("curve needs both server_secret_key and allowed_clients_dir")
    return CurveServer(context, os.path.expanduser(secret), os.path.expanduser(allowed))
