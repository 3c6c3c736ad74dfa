"""The LSL bridge's main loop: forward a capture outlet to the daemon, publish the results back, or both.

One thread alternates between the two directions (an inlet pull that waits a few milliseconds, then whatever
the subscriber has queued), so no socket is shared across threads. The loop ends when the capture outlet is
lost (unless --recover), on SIGINT/SIGTERM, or with --until-closed when the published stream closes; on the
way out the daemon's stream is closed (every frame acknowledged first) and, when publishing, the final events
that closing produces are still pushed to LSL before the outlets go.
"""
from __future__ import annotations

import signal
import sys
import time

from actseg.client.errors import DaemonError, DaemonTimeout
from actseg.client.rig import RigPublisher
from actseg.client.subscriber import Subscriber
from actseg.protocol import StreamClosed
from actseg.client.bridges.lsl_channels import LslMappingError, stream_id_for
from actseg.client.bridges.lsl_inbound import LslSource, SourceLost, SourceNotFound, resolve_source
from actseg.client.bridges.lsl_outbound import LslResultsPublisher

HEARTBEAT_S = 5.0      # keep an idle capture's stream open on the daemon (its idle timeout is 60 s by default)


def say(text: str) -> None:
    print(f"actseg bridge: {text}", file=sys.stderr, flush=True)


class _Stop:
    def __init__(self):
        self.reason = None

    def __bool__(self):
        return self.reason is not None

    def handler(self, signum, _frame):
        self.reason = signal.Signals(signum).name


def _drain(sub, publisher, stream: str, timeout: float, budget: int = 2000):
    """Hand queued published messages to the LSL publisher; returns the StreamClosed of `stream` if one came."""
    closed = None
    for _ in range(budget):
        msg = sub.recv(timeout=timeout)
        if msg is None:
            break
        if getattr(msg, "TYPE", "") == "gap":
            say(f"{msg.stream}: lost {msg.lost} published messages (seq {msg.expected}..{msg.received - 1})")
        publisher.handle(msg)
        if isinstance(msg, StreamClosed) and msg.stream == stream:
            closed = msg
        timeout = 0.001   # after the first message only take what is already queued
    return closed


def run_bridge(args, pylsl, settings: dict) -> int:
    """Forward one LSL outlet to the daemon (and its results back) until the source ends or a signal stops it;
    `settings` are the stream's keyword settings as `open` names them."""
    stream = args.stream or stream_id_for(args.name)
    stop = _Stop()
    previous = {s: signal.signal(s, stop.handler) for s in (signal.SIGINT, signal.SIGTERM)}
    sub = publisher = source = rig = None
    opened = closed_by_us = False
    forwarded = 0
    code = 0
    started = time.monotonic()
    try:
        if args.publish_lsl:
            sub = Subscriber(args.from_, [stream], control=args.control, report_gaps=True)
            publisher = LslResultsPublisher(pylsl, stream, args.lsl_prefix, stamps=args.lsl_stamps, log=say)
            if not sub.wait_ready(args.ready_timeout):
                say(f"{sub.not_ready_reason(args.ready_timeout)}; still listening")
            if args.control or sub.shards is not None:      # a shard set names its control endpoints
                try:
                    snap = sub.catch_up(stream)
                    publisher.follow(snap.incarnation)
                    publisher.learn(snap.dt, snap.lag)
                except DaemonError:
                    pass   # not open yet: its stream_opened will tell
                except DaemonTimeout as exc:
                    say(str(exc))
        if args.name:
            info = resolve_source(pylsl, args.name, stream_type=args.type, source_id=args.source_id,
                                  timeout=args.resolve_timeout)
            source = LslSource(pylsl, info, channels=args.channels, fps=args.fps, unwrap=args.unwrap,
                               recover=args.recover, batch=args.batch)
            m = source.mapping
            say(f"resolved LSL stream {m.lsl_name!r} (type {m.lsl_type!r}, source_id {m.source_id!r}, host "
                f"{m.hostname}): {source.n_lsl} {m.channel_format} channels at {1 / m.dt:g} Hz")
            if m.generic_reason:
                say(f"generic channel names ch0..: {m.generic_reason}")
            for note in m.notes:
                say(note)
            if publisher is not None:
                publisher.learn(dt=m.dt)
            rig = RigPublisher(args.to, timeout=args.timeout)
            answer = rig.open(stream, m.dims, m.dt, m.channels, **settings)
            opened = True
            if answer.resumed:
                say(f"stream {stream} was open on the daemon: resuming at counter {answer.next_counter}")
            source.open()
            say(f"forwarding {m.lsl_name!r} -> {rig.endpoint} stream {stream} ({m.dims} channels: "
                f"{', '.join(m.channels[:8])}{', ...' if m.dims > 8 else ''}); time correction "
                f"{source.correction:+.6f} s")
        if publisher is not None:
            say(f"publishing stream {stream} from {sub.endpoint} to LSL outlets {publisher.q_name!r} and "
                f"{publisher.events_name!r}")

        last_sent = time.monotonic()
        while not stop:
            if source is not None:
                try:
                    X, ts = source.pull(timeout=0.005 if sub is not None else 0.05)
                except SourceLost as exc:
                    say(f"{exc}; closing stream {stream}")
                    break
                now = time.monotonic()
                if X is not None:
                    rig.send_batch(stream, X, ts)
                    forwarded += X.shape[0]
                    last_sent = now
                elif now - last_sent > HEARTBEAT_S:
                    rig.heartbeat(stream)
                    last_sent = now
            if sub is not None:
                closed = _drain(sub, publisher, stream, 0.001 if source is not None else 0.1)
                if closed is not None and source is None and args.until_closed:
                    say(f"stream {stream} closed ({closed.reason})")
                    break
        if stop:
            say(f"{stop.reason}: stopping")
    except (SourceNotFound, LslMappingError, ValueError) as exc:
        say(str(exc))
        code = 1
    except (DaemonError, DaemonTimeout) as exc:
        say(f"daemon: {exc}")
        code = 1
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        if rig is not None:
            if opened:
                try:
                    closed = rig.close_stream(stream, timeout=args.timeout)
                    closed_by_us = True
                    say(f"forwarded {forwarded} frames in {time.monotonic() - started:.1f} s; the daemon absorbed "
                        f"{closed.frames} in stream {stream}")
                except (DaemonError, DaemonTimeout) as exc:
                    say(f"closing stream {stream}: {exc}")
                    code = code or 1
            rig.close()
        if sub is not None:
            if closed_by_us:   # the events decided at close and stream_closed are still to come
                deadline = time.monotonic() + 5.0
                while time.monotonic() < deadline:
                    if _drain(sub, publisher, stream, 0.05) is not None:
                        break
            say(f"pushed {publisher.samples_pushed} probability samples and {publisher.events_pushed} boundary "
                "events to LSL")
            publisher.close()
            sub.close()
        if source is not None:
            source.close()
    return code
