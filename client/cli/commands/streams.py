"""`actseg streams list|show NAME|close NAME`: the daemon's open streams, over its control socket.

    actseg streams list                              # one line per open stream
    actseg streams show rig-1                        # its counters, its last q and its recent boundary events
    actseg streams close rig-1                       # close it as its rig would (e.g. a replay stopped by kill -9)
    actseg streams list --control tcp://daemon:5557 --json

`list` prints stream, dims, lag, frames absorbed, the next counter the daemon expects and the latest sequence
number. `show` prints the stream's snapshot (the state a late subscriber starts from). `close` makes the daemon
close the stream exactly as a rig's close would: it publishes the stream's final events and `stream_closed` with
reason "closed_by_control", deletes its checkpoint, and prints the frames absorbed. A stream left open (its rig
crashed, or `actseg replay --resume` was interrupted) is refused to a new `open` with other settings, and resumed
by one with the same settings, until it is closed or idle for the daemon's [limits] stream_idle_timeout.

Many daemons (--shards TEXT, or ACTSEG_SHARDS without --control): every shard is asked at once. `list` merges
their streams with a shard column (--json: {"streams": [... each with "shard"], "missing": {shard: why}}), and
names on stderr each shard that did not answer; `show` and `close` go to the shard that lists the stream.

--json prints the daemon's reply as one JSON object instead. Exit status: 0; 1 when the stream is not open,
the daemon (or, with shards, any shard) does not answer within --timeout, or the shard set does not parse.
"""
from __future__ import annotations

import argparse
import json
import sys

DEFAULT_CONTROL = "tcp://127.0.0.1:5557"
SHARDS_WHAT = "list merges every shard's streams; show and close go to the shard that holds the stream"


def _fail(message: str) -> int:
    print(f"actseg streams: {message}", file=sys.stderr)
    return 1


def run(args) -> int:
    if args.action is None:
        args.parser.print_help()
        return 2
    from actseg.client.cli.shard_options import ShardOptionError, shards_from_args
    from actseg.client.control import ControlClient
    from actseg.client.curve import context_from_args
    from actseg.client.errors import DaemonError, DaemonTimeout
    from actseg.client.sharded_control import ShardedControlClient
    from actseg.protocol.describe import describe

    try:
        shards = shards_from_args(args, "control")
    except ShardOptionError as exc:
        return _fail(str(exc))
    ctx = context_from_args(args)
    if shards is None:
        where = args.control or DEFAULT_CONTROL
        client = ControlClient(where, context=ctx, timeout=args.timeout)
    else:
        where = f"any of {len(shards)} shards"
        client = ShardedControlClient(shards, context=ctx, timeout=args.timeout)
    code = 0
    try:
        if args.action == "list":
            if shards is None:
                streams, missing = client.list_streams(), {}
            else:
                listed = client.list_streams()
                streams, missing = listed.streams, listed.missing
            if args.json:
                print(json.dumps({"streams": streams, **({"missing": missing} if shards is not None else {})}))
            elif not streams and missing:
                print(f"no open streams on the {len(shards) - len(missing)} of {len(shards)} shards that answered")
            elif not streams:
                print(f"no open streams on {where}")
            else:
                shard_col = f"{'shard':>5} " if shards is not None else ""
                print(f"{shard_col}{'stream':<24} {'dims':>4} {'lag':>4} {'frames':>9} {'next_counter':>12} "
                      f"{'seq':>8}")
                for s in streams:
                    shard = f"{s['shard']:>5} " if shards is not None else ""
                    print(f"{shard}{s['stream']:<24} {s['dims']:>4} {s['lag']:>4} {s['frames']:>9} "
                          f"{s['next_counter']:>12} {s['seq']:>8}")
            for shard, why in missing.items():
                code = _fail(f"shard {shard} did not answer, its streams are not listed: {why}")
        elif args.action == "show":
            snap = client.snapshot(args.name)
            if args.json:
                print(json.dumps(describe(snap)))
            else:
                _print_snapshot(snap)
        else:
            closed = client.close_stream(args.name)
            if args.json:
                print(json.dumps(describe(closed)))
            else:
                print(f"closed stream {closed.stream}: {closed.frames} frames absorbed, next counter "
                      f"{closed.next_counter}")
    except DaemonError as exc:
        return _fail(exc.message)
    except DaemonTimeout as exc:
        return _fail(str(exc))
    finally:
        client.close()
        if ctx is not None:
            ctx.term()
    return code


def _print_snapshot(snap) -> None:
    print(f"stream {snap.stream}: dims {snap.dims}, dt {snap.dt:g} s, lag {snap.lag}, step {snap.step}, "
          f"next counter {snap.next_counter}, seq {snap.seq}")
    if snap.frame is None:
        print("no analysis frame yet")
    else:
        print(f"last analysis frame starts at input frame {snap.frame}; q(D) = {float(snap.q[-1]):.4f}")
    print(f"{len(snap.events)} recent boundary event(s)" + (":" if snap.events else ""))
    for e in snap.events:
        state = ("final" if e["final"] else "provisional") + ("" if e["confirmed"] else ", retracted")
        print(f"  {e['id']}: frame {e['frame']}, t = {e['time']:.3f} s, p = {e['p']:.3f}, "
              f"revision {e['revision']} ({state})")


def add_parser(subparsers) -> None:
    from actseg.client.cli.shard_options import add_shards_option
    from actseg.client.curve import add_curve_arguments

    p = subparsers.add_parser("streams", help="list, show or close the daemon's open streams",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--control", metavar="ENDPOINT", default=None,
                        help=f"the daemon's control endpoint (default {DEFAULT_CONTROL})")
    add_shards_option(common, SHARDS_WHAT)
    common.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for an answer (default 5)")
    common.add_argument("--json", action="store_true", help="print the daemon's reply as one JSON object")
    add_curve_arguments(common)
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    actions.add_parser("list", parents=[common], help="one line per open stream",
                       description="List the daemon's open streams: dims, lag, frames, next counter, seq.")
    show = actions.add_parser("show", parents=[common], help="a stream's state and recent boundary events",
                              description="Print a stream's snapshot: counters, last q and recent events.")
    show.add_argument("name", metavar="NAME", help="stream id")
    close = actions.add_parser("close", parents=[common], help="close a stream as its rig would",
                               description="Close a stream on the daemon as its rig's close would: final "
                                           "events, stream_closed reason closed_by_control.")
    close.add_argument("name", metavar="NAME", help="stream id")
    p.set_defaults(func=run, parser=p, action=None)
