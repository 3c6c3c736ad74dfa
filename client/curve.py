"""CurveZMQ for clients: a ZeroMQ context whose sockets are Curve clients of one daemon.

    ctx = curve_context("~/.actseg/rig-1.key_secret", "/etc/actseg/curve/server.key")
    rig = RigPublisher("tcp://daemon:5555", context=ctx)        # Subscriber, ControlClient: the same
    ...
    rig.close(); ctx.term()

pyzmq applies a context's socket options to every socket it creates, so the rig, subscriber and control
clients need no Curve-specific code: they are given the context. The client's own pair is its .key_secret
certificate (both keys); the server's public key is the daemon's .key (made by `actseg keys create`).
"""
from __future__ import annotations

from pathlib import Path

import zmq
import zmq.asyncio
import zmq.auth


def load_client_keys(client_secret_file, server_public_file) -> tuple[bytes, bytes, bytes]:
    """(client public, client secret, server public), Z85."""
    public, secret = zmq.auth.load_certificate(Path(client_secret_file).expanduser())
    if secret is None:
        raise ValueError(f"{client_secret_file}: holds no secret key (give the client's .key_secret file)")
    server_public, _ = zmq.auth.load_certificate(Path(server_public_file).expanduser())
    return public, secret, server_public


def configure_curve_client(target, client_secret_file, server_public_file) -> None:
    """Set the Curve client options on a socket or a context (then on every socket it creates)."""
    public, secret, server_public = load_client_keys(client_secret_file, server_public_file)
    target.setsockopt(zmq.CURVE_PUBLICKEY, public)
    target.setsockopt(zmq.CURVE_SECRETKEY, secret)
    target.setsockopt(zmq.CURVE_SERVERKEY, server_public)


def curve_context(client_secret_file, server_public_file, asyncio: bool = False) -> zmq.Context:
    """A new context (zmq.asyncio with asyncio=True) whose sockets all talk Curve to that server."""
    ctx = zmq.asyncio.Context() if asyncio else zmq.Context()
    configure_curve_client(ctx, client_secret_file, server_public_file)
    return ctx


def context_from_args(args, asyncio: bool = False) -> zmq.Context | None:
    """For CLI commands with --curve-key/--curve-server-key: a Curve context, or None (plain)."""
    key, server = getattr(args, "curve_key", None), getattr(args, "curve_server_key", None)
    if not key and not server:
        return None
    if not key or not server:
        raise SystemExit("actseg: --curve-key and --curve-server-key go together")
    return curve_context(key, server, asyncio=asyncio)


def add_curve_arguments(parser) -> None:
    parser.add_argument("--curve-key", metavar="FILE", default=None,
                        help="this client's Curve secret certificate (NAME.key_secret from `actseg keys create`)")
    parser.add_argument("--curve-server-key", metavar="FILE", default=None,
                        help="the daemon's public Curve certificate (its .key)")
