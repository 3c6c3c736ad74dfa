"""`actseg bridge lsl`: connect actseg to Lab Streaming Layer.

    actseg bridge lsl --name MocapRig --to tcp://127.0.0.1:5555                # capture outlet -> daemon
    actseg bridge lsl --name MocapRig --to tcp://127.0.0.1:5555 --channels arms --order 3
    actseg bridge lsl --name MocapRig --to tcp://127.0.0.1:5555 --publish-lsl  # ... and the results back to LSL
    actseg bridge lsl --publish-lsl --stream rig-1 --from tcp://127.0.0.1:5556 # results of any stream -> LSL

Capture -> daemon (--name): resolves the LSL outlet called NAME, opens an actseg stream (default id: the LSL
name) with the outlet's channel labels (<desc><channels><channel><label>; generic ch0.. otherwise), dt = 1 /
nominal rate (--fps for irregular streams) and channels in degrees converted to radians; forwards every
sample in batches with its LSL timestamp plus the inlet's time correction, numbered by a running count. Ends
when the outlet goes away (or keeps waiting for it with --recover), or on Ctrl-C / SIGTERM, closing the
stream on the daemon.

Results -> LSL (--publish-lsl): subscribes to the daemon's updates and events for the stream and pushes them
into two outlets: PREFIX-boundary-prob (1 channel, q_t(D) for frame t-D, stamped at frame t-D's time) and
PREFIX-boundaries (Markers, one JSON string per boundary event, stamped at the boundary). LabRecorder then
records them next to the capture.

Many daemons (--shards TEXT, or ACTSEG_SHARDS without --to/--from/--control): the capture goes to the shard
that holds the stream, else to its hashed shard, and the results come from every shard's publish endpoint.

liblsl's configuration comes from LSLAPICFG when set (or --lsl-config FILE); keep discovery on one machine
with a file holding `[multicast] ResolveScope = machine` (see tests/data/lsl/lsl_api.cfg).
"""
from __future__ import annotations

import argparse
import sys


DEFAULT_FROM = "tcp://127.0.0.1:5556"


def _fail(message: str) -> int:
    print(f"actseg bridge lsl: {message}", file=sys.stderr)
    return 2


def run_lsl(args) -> int:
    from actseg.client.bridges.lsl_setup import LslUnavailable, import_pylsl
    from actseg.client.cli.shard_options import ShardOptionError, shards_from_args
    from actseg.protocol.limits import STREAM_ID_RE

    if not args.name and not args.publish_lsl:
        return _fail("give --name NAME (forward an LSL outlet) and/or --publish-lsl (results to LSL)")
    try:
        shards = shards_from_args(args, "to", "from_", "control")
    except ShardOptionError as exc:
        return _fail(str(exc))
    if shards is not None:        # the rig and the subscriber take a ShardSet where they take an endpoint
        args.to = args.from_ = shards
    elif args.from_ is None:
        args.from_ = DEFAULT_FROM
    if args.name and not args.to:
        return _fail("--name needs --to ENDPOINT (the daemon's ingest endpoint)")
    if not args.name and not args.stream:
        return _fail("--publish-lsl without --name needs --stream ID (the daemon stream to publish)")
    if args.stream and not STREAM_ID_RE.fullmatch(args.stream):
        return _fail(f"--stream {args.stream!r}: 1-64 characters of A-Z a-z 0-9 _ . -")
    if args.batch < 1:
        return _fail("--batch must be >= 1")
    try:
        pylsl = import_pylsl(args.lsl_config)   # before any other LSL call, so the configuration applies
    except LslUnavailable as exc:
        print(f"actseg bridge lsl: {exc}", file=sys.stderr)
        return 1
    from actseg.client.bridges.lsl_bridge import run_bridge
    from actseg.client.cli.model_options import model_settings
    return run_bridge(args, pylsl, model_settings(args))


def _add_lsl(sub) -> None:
    from actseg.client.cli.model_options import add_model_options

    p = sub.add_parser("lsl", help="Lab Streaming Layer: forward an outlet to the daemon, publish results to LSL",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    cap = p.add_argument_group("capture -> daemon")
    cap.add_argument("--name", metavar="NAME", default=None, help="the LSL stream (outlet) name to forward")
    cap.add_argument("--type", metavar="TYPE", default=None, help="only an LSL stream of this type")
    cap.add_argument("--source-id", metavar="ID", default=None, help="only the LSL stream with this source_id")
    cap.add_argument("--to", metavar="ENDPOINT", default=None, help="the daemon's ingest endpoint")
    cap.add_argument("--channels", metavar="SPEC", default=None,
                     help="forward only these channels: names, globs or presets (see actseg channels)")
    cap.add_argument("--fps", type=float, default=None, help="frame rate, overriding the nominal rate")
    cap.add_argument("--unwrap", action="store_true",
                     help="unwrap angles along time (a joint crossing +-180 degrees stays continuous)")
    cap.add_argument("--batch", type=int, default=256, metavar="N",
                     help="at most N samples per message (default 256; each message takes what has arrived)")
    cap.add_argument("--recover", action="store_true",
                     help="when the outlet disappears, wait for it to come back instead of closing the stream")
    cap.add_argument("--resolve-timeout", type=float, default=30.0, metavar="S",
                     help="seconds to look for the LSL stream (default 30)")
    cap.add_argument("--timeout", type=float, default=30.0, metavar="S",
                     help="seconds to wait for the daemon's answers (default 30)")
    pub = p.add_argument_group("results -> LSL")
    pub.add_argument("--publish-lsl", action="store_true",
                     help="push the daemon's boundary probabilities and events for the stream into LSL outlets")
    pub.add_argument("--from", dest="from_", metavar="ENDPOINT", default=None,
                     help=f"the daemon's publish endpoint (default {DEFAULT_FROM})")
    pub.add_argument("--control", metavar="ENDPOINT", default=None,
                     help="the daemon's control endpoint: learn an already open stream's settings from a snapshot")
    pub.add_argument("--lsl-prefix", metavar="PREFIX", default=None,
                     help="outlet names PREFIX-boundary-prob and PREFIX-boundaries (default: the stream id)")
    pub.add_argument("--lsl-stamps", choices=("auto", "source", "arrival"), default="auto",
                     help="stamp results with the stream's own times (source: LSL clock readings, e.g. from "
                          "--name), on arrival, or decide from the first update (auto, default)")
    pub.add_argument("--until-closed", action="store_true",
                     help="without --name: exit once the published stream closes")
    pub.add_argument("--ready-timeout", type=float, default=5.0, metavar="S",
                     help="seconds to wait for the daemon's first heartbeat (default 5)")
    p.add_argument("--stream", metavar="ID", default=None, help="actseg stream id (default: the LSL name)")
    from actseg.client.cli.shard_options import add_shards_option
    add_shards_option(p, "the capture goes to the stream's shard and the results come from every shard")
    p.add_argument("--lsl-config", metavar="FILE", default=None,
                   help="liblsl configuration file (sets LSLAPICFG; default: an existing LSLAPICFG or liblsl's "
                        "search path)")
    add_model_options(p)
    p.set_defaults(func=run_lsl)


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("bridge", help="bridges to other streaming systems (lsl)",
                              description="Bridges between actseg and other streaming systems.")
    sub = p.add_subparsers(dest="bridge", metavar="SYSTEM")
    _add_lsl(sub)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
