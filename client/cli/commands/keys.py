"""`actseg keys`: CurveZMQ key pairs for the daemon and its clients.

    actseg keys create server --dir /etc/actseg/curve              # server.key + server.key_secret
    actseg keys create rig-1 --dir ~/.actseg                         # one pair per client (rig, subscriber)
    actseg keys allow ~/.actseg/rig-1.key --clients-dir /etc/actseg/curve/clients   # admit a client
    actseg keys show ~/.actseg/rig-1.key                             # print the Z85 public key

A pair is two files in zmq.auth's certificate format: NAME.key holds the public key (share it), NAME.key_secret
holds both keys (keep it: mode 0600, never copy it off the machine that uses it). The daemon takes
`[curve] server_secret_key` (its .key_secret) and `[curve] allowed_clients_dir` (a directory of the clients'
public .key files); a client takes its own .key_secret and the server's public .key
(`--curve-key`, `--curve-server-key` of `actseg replay` / `actseg watch`). The daemon re-reads the directory on
SIGHUP, so `allow` (or deleting a file: revoke) takes effect without a restart.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

from actseg.protocol.limits import STREAM_ID_RE


def _create(args) -> int:
    import zmq.auth

    directory = Path(args.dir).expanduser()
    directory.mkdir(parents=True, exist_ok=True, mode=0o700)
    for name in args.names:
        if not STREAM_ID_RE.fullmatch(name):
            print(f"actseg keys: {name!r}: use 1-64 characters of [A-Za-z0-9_.-]", file=sys.stderr)
            return 2
        public, secret = directory / f"{name}.key", directory / f"{name}.key_secret"
        if (public.exists() or secret.exists()) and not args.force:
            print(f"actseg keys: {public} exists (use --force to replace it)", file=sys.stderr)
            return 1
        # create_certificates writes into the directory; the secret file gets 0600 before anything is in it
        old = os.umask(0o077)
        try:
            public_file, secret_file = zmq.auth.create_certificates(str(directory), name)
        finally:
            os.umask(old)
        os.chmod(secret_file, 0o600)
        os.chmod(public_file, 0o644)
        key, _ = zmq.auth.load_certificate(public_file)
        print(f"{name}: public {public_file}  secret {secret_file}  key {key.decode()}")
    return 0


def _allow(args) -> int:
    import zmq.auth

    target = Path(args.clients_dir).expanduser()
    target.mkdir(parents=True, exist_ok=True)
    for cert in args.public_keys:
        path = Path(cert).expanduser()
        try:
            _key, secret = zmq.auth.load_certificate(path)
        except (OSError, ValueError) as exc:
            print(f"actseg keys: {path}: not a Curve certificate ({exc})", file=sys.stderr)
            return 1
        if secret is not None or not path.name.endswith(".key"):
            print(f"actseg keys: {path}: give the public NAME.key, never the secret", file=sys.stderr)
            return 1
        shutil.copyfile(path, target / path.name)
        os.chmod(target / path.name, 0o644)
        print(f"allowed {path.name} in {target} (send SIGHUP to a running daemon to reload)")
    return 0


def _show(args) -> int:
    import zmq.auth

    try:
        public, _secret = zmq.auth.load_certificate(Path(args.file).expanduser())
    except (OSError, ValueError) as exc:
        print(f"actseg keys: {args.file}: not a Curve certificate ({exc})", file=sys.stderr)
        return 1
    print(public.decode())
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("keys", help="create and allow CurveZMQ key pairs", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="keys_command", metavar="ACTION")
    c = sub.add_parser("create", help="create NAME.key (public) and NAME.key_secret (secret, 0600)")
    c.add_argument("names", nargs="+", metavar="NAME")
    c.add_argument("--dir", default=".", help="directory for the files (default: the current one)")
    c.add_argument("--force", action="store_true", help="replace existing files")
    c.set_defaults(func=_create)
    a = sub.add_parser("allow", help="copy clients' public keys into the daemon's allowed-clients directory")
    a.add_argument("public_keys", nargs="+", metavar="NAME.key")
    a.add_argument("--clients-dir", required=True, help="the daemon's [curve] allowed_clients_dir")
    a.set_defaults(func=_allow)
    s = sub.add_parser("show", help="print the Z85 public key of a certificate")
    s.add_argument("file")
    s.set_defaults(func=_show)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
