"""`actseg serve`: run the streaming daemon (rigs -> ZeroMQ -> one online segmenter per stream -> subscribers).

Settings: built-in defaults < --config FILE (TOML; every key is explained in deploy/config/actseg.toml) < flags.
Binds loopback by default: ingest tcp://127.0.0.1:5555 (ROUTER), publish :5556 (PUB), control :5557 (ROUTER),
metrics http://127.0.0.1:9108/metrics. Logs are JSON lines on stderr. SIGTERM/SIGINT: stop intake, drain,
close streams, exit 0. Under systemd (NOTIFY_SOCKET) it sends READY=1, WATCHDOG=1 and STOPPING=1.
An address already in use (or otherwise unbindable) ends start-up at once, before the engine warm-up, with exit
status 1 and one line naming the address and the flag or config key that moves it: the sentence itself when
stderr is a terminal, a JSON log line with that sentence as its msg otherwise.
A --state-dir belongs to one daemon: it holds a lock on DIR/daemon.lock (with its pid) while it runs, and a second
`actseg serve` on the same directory exits 1 in the same way, naming the pid of the one that holds it. The OS
releases the lock when the daemon ends, even by kill -9, so no stale lock is ever left to remove.
"""
from __future__ import annotations

import argparse
import json
import sys


def run(args) -> int:
    from actseg.service.daemon.config import ConfigError, load_config
    from actseg.service.daemon.logs import setup_logging

    overrides = {"ingest": args.ingest, "publish": args.publish, "control": args.control,
                 "state_dir": args.state_dir, "metrics_port": args.metrics_port, "record_dir": args.record_dir,
                 "metrics_bind": args.metrics_bind, "curve.server_secret_key": args.curve_secret_key,
                 "curve.allowed_clients_dir": args.curve_allowed_clients}
    try:
        config = load_config(args.config, overrides)
    except ConfigError as exc:
        # stderr carries JSON lines only, even before logging is set up
        print(json.dumps({"level": "error", "logger": "actseg.daemon", "msg": "invalid configuration",
                          "error": str(exc)}), file=sys.stderr)
        return 2
    from actseg.service.daemon.addresses import StartupError, check_addresses
    try:       # before the daemon's imports and warm-up: a state dir in use or a port in use is said at once
        if config.state_dir:
            from actseg.service.daemon.checkpoints import check_directory_free
            check_directory_free(config.state_dir)
        check_addresses(config)
    except StartupError as exc:
        return _startup_failed(exc)
    log = setup_logging(args.log_level or config.log.level)
    from actseg.service.daemon.server import run_daemon
    try:
        return run_daemon(config)
    except StartupError as exc:   # taken between the check and the bind
        return _startup_failed(exc)
    except OSError as exc:   # e.g. a port already in use
        log.error("could not start", extra={"error": str(exc)})
        return 1
    except Exception as exc:  # zmq.ZMQError (bind failures) and anything unforeseen: logged as JSON, exit 1
        log.critical("daemon failed", extra={"error": f"{type(exc).__name__}: {exc}"}, exc_info=True)
        return 1


def _startup_failed(exc) -> int:
    """One line on stderr, no traceback: the sentence itself in a terminal; under a supervisor (stderr not a
    terminal: journald, a container runtime) a JSON log line like every other, whose msg is that sentence."""
    if sys.stderr.isatty():
        print(f"actseg serve: {exc}", file=sys.stderr, flush=True)
    else:
        print(json.dumps({"level": "error", "logger": "actseg.daemon", "msg": str(exc), **exc.fields}),
              file=sys.stderr, flush=True)
    return 1


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("serve", help="run the streaming segmentation daemon", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", metavar="FILE", default=None, help="TOML configuration file")
    p.add_argument("--ingest", metavar="ENDPOINT", default=None,
                   help="ROUTER endpoint for rigs (default tcp://127.0.0.1:5555)")
    p.add_argument("--publish", metavar="ENDPOINT", default=None,
                   help="PUB endpoint for subscribers (default tcp://127.0.0.1:5556)")
    p.add_argument("--control", metavar="ENDPOINT", default=None,
                   help="ROUTER endpoint for status, stream lists and snapshots (default tcp://127.0.0.1:5557)")
    p.add_argument("--state-dir", metavar="DIR", default=None, help="directory for per-stream checkpoints")
    p.add_argument("--metrics-port", metavar="N", type=int, default=None,
                   help="Prometheus /metrics port (default 9108; 0 turns it off)")
    p.add_argument("--metrics-bind", metavar="ADDR", default=None, help="metrics bind address (default 127.0.0.1)")
    p.add_argument("--record-dir", metavar="DIR", default=None,
                   help="archive every stream's incoming frames as .npz sessions that `actseg replay` plays back")
    p.add_argument("--curve-secret-key", metavar="FILE", default=None,
                   help="CurveZMQ: the daemon's NAME.key_secret (`actseg keys create`); needs --curve-allowed-clients")
    p.add_argument("--curve-allowed-clients", metavar="DIR", default=None,
                   help="CurveZMQ: directory of the public NAME.key files of the clients allowed in (SIGHUP reloads)")
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"), default=None,
                   help="override [log] level")
    p.set_defaults(func=run)
