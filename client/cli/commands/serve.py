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

--shards N (or [shards] count): N daemons on this host, shard i on the configured ports + 10*i, metrics port + i
and state directory STATE_DIR/shard-i, under a supervisor that restarts a crashed one from its checkpoints. Its
"shards ready" log line holds the shard set for the clients' --shards (docs/operations.md, "Shards on one
host"). --shard-index I runs shard I alone (what the supervisor and the systemd unit actseg@I.service start).
"""
from __future__ import annotations

import argparse
import json
import sys


# the flags a shard's own command line repeats (the supervisor's children load the same configuration)
_FORWARDED = ("config", "ingest", "publish", "control", "state_dir", "metrics_port", "metrics_bind", "record_dir",
              "curve_secret_key", "curve_allowed_clients", "log_level")


def run(args) -> int:
    from actseg.service.daemon.config import ConfigError, load_config
    from actseg.service.daemon.logs import setup_logging
    from actseg.service.daemon.shard_layout import shard_config, shard_set

    overrides = {"ingest": args.ingest, "publish": args.publish, "control": args.control,
                 "state_dir": args.state_dir, "metrics_port": args.metrics_port, "record_dir": args.record_dir,
                 "metrics_bind": args.metrics_bind, "curve.server_secret_key": args.curve_secret_key,
                 "curve.allowed_clients_dir": args.curve_allowed_clients, "shards.count": args.shards}
    index = args.shard_index
    try:
        config = load_config(args.config, overrides)
        count = config.shards.count
        sharded = count > 1 or index is not None or args.print_shard_set
        text = shard_set(config, count).to_text() if sharded else None   # its errors are configuration errors
        if index is not None:
            config = shard_config(config, index, count)
    except ConfigError as exc:
        # stderr carries JSON lines only, even before logging is set up
        print(json.dumps({"level": "error", "logger": "actseg.daemon", "msg": "invalid configuration",
                          "error": str(exc)}), file=sys.stderr)
        return 2
    if args.print_shard_set:
        print(text)
        return 0
    if count > 1 and index is None:
        return _supervise(args, config)
    from actseg.service.daemon.addresses import StartupError, check_addresses
    try:       # before the daemon's imports and warm-up: a state dir in use or a port in use is said at once
        if config.state_dir:
            from actseg.service.daemon.checkpoints import check_directory_free
            check_directory_free(config.state_dir)
        check_addresses(config)
    except StartupError as exc:
        return _startup_failed(exc, index)
    log = setup_logging(args.log_level or config.log.level, fields=None if index is None else {"shard": index})
    if index is not None:
        log.info("serving as one shard of a set", extra={"shard_count": count, "shards": text})
    from actseg.service.daemon.server import run_daemon
    try:
        return run_daemon(config)
    except StartupError as exc:   # taken between the check and the bind
        return _startup_failed(exc, index)
    except OSError as exc:   # e.g. a port already in use
        log.error("could not start", extra={"error": str(exc)})
        return 1
    except Exception as exc:  # zmq.ZMQError (bind failures) and anything unforeseen: logged as JSON, exit 1
        log.critical("daemon failed", extra={"error": f"{type(exc).__name__}: {exc}"}, exc_info=True)
        return 1


def _supervise(args, config) -> int:
    """N shards: this process supervises them (service/daemon/shard_supervisor.py); each is this command again
    with --shard-index."""
    from actseg.service.daemon.addresses import StartupError
    from actseg.service.daemon.logs import setup_logging
    from actseg.service.daemon.shard_supervisor import ShardSupervisor

    log = setup_logging(args.log_level or config.log.level)
    flags = []
    for name in _FORWARDED:
        value = getattr(args, name)
        if value is not None:
            flags += ["--" + name.replace("_", "-"), str(value)]
    count = config.shards.count

    def command(index: int) -> list[str]:
        return [sys.executable, "-m", "actseg.client.cli", "serve", *flags, "--shards", str(count),
                "--shard-index", str(index)]

    try:
        return ShardSupervisor(config, command).run()
    except StartupError as exc:
        return _startup_failed(exc)
    except Exception as exc:   # anything unforeseen: logged as JSON, exit 1 (the children die with this process)
        log.critical("shard supervisor failed", extra={"error": f"{type(exc).__name__}: {exc}"}, exc_info=True)
        return 1


def _startup_failed(exc, index: int | None = None) -> int:
    """One line on stderr, no traceback: the sentence itself in a terminal; under a supervisor (stderr not a
    terminal: journald, a container runtime) a JSON log line like every other, whose msg is that sentence (and,
    from shard `index`, its "shard")."""
    shard = {} if index is None else {"shard": index}
    if sys.stderr.isatty():
        print(f"actseg serve: {'' if index is None else f'shard {index}: '}{exc}", file=sys.stderr, flush=True)
    else:
        print(json.dumps({"level": "error", "logger": "actseg.daemon", "msg": str(exc), **shard, **exc.fields}),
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
    p.add_argument("--shards", metavar="N", type=int, default=None,
                   help="run N daemons on this host under a supervisor, shard i on the ports + 10*i, metrics port + i "
                        "and STATE_DIR/shard-i (default 1: one daemon; [shards] count)")
    p.add_argument("--shard-index", metavar="I", type=int, default=None,
                   help="run only shard I of the N (its ports, metrics port and state directory); what the "
                        "supervisor and the systemd unit actseg@I.service start")
    p.add_argument("--print-shard-set", action="store_true",
                   help="print the shard set of this configuration (the clients' --shards) and exit")
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"), default=None,
                   help="override [log] level")
    p.set_defaults(func=run)
