"""`actseg watch --from ENDPOINT`: follow the daemon's published boundaries.

    actseg watch --from tcp://127.0.0.1:5556                         # live table (in a terminal)
    actseg watch --from tcp://127.0.0.1:5556 --stream rig-1 --jsonl out.jsonl --until-closed

The live table (a terminal, no --jsonl -) has one row per stream: its state, the settings it runs on (its latest
stream_profile: "movements preset", "calibrated 10 s", "fixed", "failed"), q_t(D) now and recently, and its
standing events (the latest revision of each event id, retracted ones dropped) in time order with their count;
"?" marks a provisional event (not final yet: it may still move or be retracted).

JSON lines (--jsonl OUT, or stdout when it is not a terminal), every field of every published message:
    {"type": "stream_opened", "stream": s, "incarnation": i, "seq": n, "dims": L, "dt": seconds, ...}
    {"type": "update", "stream": s, "incarnation": i, "seq": n, "frame": t, "lag": D, "p": q_t(D), "ts": seconds}
    {"type": "boundary", "stream": s, "incarnation": i, "frame": b, "time": seconds, "p": p, "seq": n,
     "id": "s:e0", "revision": r, "final": bool, "confirmed": bool}
    {"type": "stream_closed", "stream": s, "incarnation": i, "seq": n, "frames": T, "reason": why}
An event is published again at each revision (same id); its final line says whether it stands
(confirmed) or is retracted. actseg.client.boundary_events.standing(lines) gives the events that stand.
A stream closed and opened again (same name, any settings) is followed as a new incarnation: its lines carry the
new incarnation, seq and event ids start again, and stderr says so. Lost messages (sequence gaps) are reported on
stderr. With --control the view first catches up from a snapshot
of each named stream. "actseg watch: subscribed" on stderr means the subscription is live. Without a daemon
heartbeat within --ready-timeout it exits with status 1 and says why, as far as the connection's handshake tells
(nothing listens there; the daemon refused this Curve key; it requires Curve; the server key is wrong); --wait
keeps listening instead (a daemon still to start).

Many daemons (--shards TEXT, or ACTSEG_SHARDS without --from/--control): watch subscribes to every shard's
publish endpoint and shows all their streams as one; "subscribed" comes once every shard's heartbeat has arrived
(without them, the message names each shard not heard from), and each named --stream is caught up from a
snapshot of the shard that holds it.
"""
from __future__ import annotations

import argparse
import sys
import time


DEFAULT_FROM = "tcp://127.0.0.1:5556"


def run(args) -> int:
    from actseg.client.cli.shard_options import ShardOptionError, shards_from_args
    from actseg.client.jsonl import JsonlWriter
    from actseg.client.subscriber import SequenceGap, Subscriber
    from actseg.protocol import StreamClosed, StreamOpened, StreamProfile

    try:
        shards = shards_from_args(args, "from_", "control")
    except ShardOptionError as exc:
        print(f"actseg watch: {exc}", file=sys.stderr)
        return 2
    source = (args.from_ or DEFAULT_FROM) if shards is None else shards
    jsonl_path = args.jsonl or (None if sys.stdout.isatty() else "-")
    live = sys.stdout.isatty() and jsonl_path != "-"
    writer = JsonlWriter(jsonl_path) if jsonl_path else None
    from actseg.client.curve import context_from_args
    ctx = context_from_args(args)              # Curve keys given: an encrypted, authenticated subscription
    sub = Subscriber(source, args.stream, control=args.control, report_gaps=True, context=ctx)
    where = sub.endpoint
    open_streams = set()
    incarnations: dict = {}                    # stream -> the incarnation followed
    view = live_ctx = None
    if live:
        from rich.console import Console
        from rich.live import Live
        from actseg.client.cli.live_view import LiveView
        view = LiveView()
        live_ctx = Live(view.render(f"actseg watch {where}"), console=Console(), refresh_per_second=8)
        live_ctx.start()
    last_flush = last_message = time.monotonic()
    code = 0
    try:
        if sub.wait_ready(args.ready_timeout):
            print(f"actseg watch: subscribed to {where}", file=sys.stderr, flush=True)
        elif not args.wait:
            print(f"actseg watch: {sub.not_ready_reason(args.ready_timeout)}; giving up (--wait keeps listening)",
                  file=sys.stderr, flush=True)
            return 1
        else:
            print(f"actseg watch: {sub.not_ready_reason(args.ready_timeout)}; still listening (--wait)",
                  file=sys.stderr, flush=True)
        if (args.control or shards is not None) and args.stream:
            from actseg.client.errors import DaemonError, DaemonTimeout
            for stream in args.stream:
                try:
                    snap = sub.catch_up(stream)
                    open_streams.add(stream)
                    incarnations.setdefault(stream, snap.incarnation)
                    print(f"actseg watch: caught up with {stream} at seq {snap.seq} (frame {snap.frame})",
                          file=sys.stderr, flush=True)
                except DaemonError:
                    pass   # not open yet: its stream_opened will come
                except DaemonTimeout as exc:
                    print(f"actseg watch: {exc}", file=sys.stderr, flush=True)
        while True:
            msg = sub.recv(timeout=0.1)
            now = time.monotonic()
            if msg is not None:
                last_message = now
                incarnation = getattr(msg, "incarnation", None)
                if incarnation is not None and incarnations.get(msg.stream, incarnation) != incarnation:
                    print(f"actseg watch: {msg.stream}: re-opened (incarnation {incarnation}, after "
                          f"{incarnations[msg.stream]}): following it", file=sys.stderr, flush=True)
                if incarnation is not None:
                    incarnations[msg.stream] = incarnation
                if isinstance(msg, SequenceGap):
                    print(f"actseg watch: {msg.stream}: lost {msg.lost} messages (seq {msg.expected}.."
                          f"{msg.received - 1})", file=sys.stderr, flush=True)
                elif writer is not None:
                    writer.write(msg)
                if view is not None:
                    view.apply(msg)
                if isinstance(msg, StreamProfile):
                    print(f"actseg watch: {msg.stream}: {describe_profile(msg)}", file=sys.stderr, flush=True)
                if isinstance(msg, StreamOpened):
                    open_streams.add(msg.stream)
                elif isinstance(msg, StreamClosed):
                    open_streams.discard(msg.stream)
                    if args.until_closed and not open_streams:
                        break
            elif args.idle_timeout and now - last_message > args.idle_timeout:
                print(f"actseg watch: nothing for {args.idle_timeout:g} s; giving up", file=sys.stderr)
                code = 1
                break
            if now - last_flush > 0.25:
                last_flush = now
                if writer is not None:
                    writer.flush()
                if live_ctx is not None:
                    live_ctx.update(view.render(f"actseg watch {where}"))
    except KeyboardInterrupt:
        pass
    finally:
        if live_ctx is not None:
            live_ctx.update(view.render(f"actseg watch {where}"))
            live_ctx.stop()
        if writer is not None:
            writer.close()
        sub.close()
        if ctx is not None:
            ctx.term()
    return code


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("watch", help="follow live boundary probabilities and events", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--from", dest="from_", metavar="ENDPOINT", default=None,
                   help=f"the daemon's publish endpoint (default {DEFAULT_FROM})")
    p.add_argument("--stream", metavar="NAME", action="append", default=None,
                   help="only this stream (repeatable; default: all)")
    p.add_argument("--jsonl", metavar="OUT", default=None, help="write JSON lines here (- = stdout)")
    p.add_argument("--until-closed", action="store_true",
                   help="exit once the watched streams are closed (every stream seen open has closed)")
    p.add_argument("--control", metavar="ENDPOINT", default=None,
                   help="the daemon's control endpoint: catch up on --stream from a snapshot first")
    p.add_argument("--ready-timeout", type=float, default=5.0,
                   help="seconds to wait for the first daemon heartbeat (default 5); without one, exit with status "
                        "1 saying why (nothing listens, the daemon refused this Curve key, ...) unless --wait")
    p.add_argument("--wait", action="store_true",
                   help="keep listening when no daemon heartbeat came within --ready-timeout (a daemon that is "
                        "still to start)")
    p.add_argument("--idle-timeout", type=float, default=None,
                   help="exit with status 1 after this many seconds without any message")
    from actseg.client.cli.shard_options import add_shards_option
    add_shards_option(p, "watch subscribes to every shard's publish endpoint and catches each --stream up from "
                         "the shard that holds it")
    from actseg.client.curve import add_curve_arguments
    add_curve_arguments(p)
    p.set_defaults(func=run)


def describe_profile(msg) -> str:
    """One line on the settings a stream uses, as `watch` prints it when a stream_profile arrives."""
    import numpy as np

    noise = np.atleast_1d(np.asarray(msg.noise_sd, dtype=float))
    noise_text = f"{noise[0]:.3g}" if noise.size == 1 else f"{np.median(noise):.3g} (median of {noise.size})"
    head = {"fixed": "fixed settings", "preset": f"{msg.granularity} preset (calibration to come)",
            "calibrated": f"calibrated on {msg.seconds:.0f} s", "failed": "calibration failed"}[msg.status]
    text = (f"{head} from frame {msg.frame}: order {msg.order}, noise_sd {noise_text}, coef_var {msg.coef_var:.3g}, "
            f"hazard {msg.hazard:.3g}/analysis frame")
    return text + (f"; {msg.message}" if msg.status == "failed" and msg.message else "")
