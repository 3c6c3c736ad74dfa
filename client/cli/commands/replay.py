"""`actseg replay INPUT`: play a recorded session through the daemon (--to) or the same engine in-process (--local).

    actseg replay session.npz --to tcp://127.0.0.1:5555 --speed 1.0     # real time (default)
    actseg replay session.npz --to tcp://127.0.0.1:5555 --speed max     # as fast as the daemon takes it
    actseg replay 86_01.amc --channels arms --local --jsonl out.jsonl   # no daemon: JSON lines of the results

INPUT is a session recorded by `actseg serve --record-dir` (replayed with its original counters and timestamps),
an .npz with X (T x L) and dt, or any format actseg.client.readers understands. With --local the output lines are
exactly those `actseg watch --jsonl` writes for a replay through a daemon with built-in defaults.

Stopping a replay through a daemon. Ctrl-C (SIGINT) or SIGTERM closes the stream on the daemon (subscribers get
its final events and `stream_closed`), says so in one line and exits 130 (SIGINT) or 143 (SIGTERM). With
--resume the stream is left open instead, and the same command with --resume continues it where the daemon
stands (its next counter; also after a daemon restart with --state-dir), giving the same output as a replay that
was never interrupted. A stream that is already open on the daemon is refused without --resume; the message says
what to do: --resume, another --stream, `actseg streams close NAME`, or wait for the daemon's idle timeout.

Many daemons (--shards TEXT, or ACTSEG_SHARDS when neither --to nor --local is given): the stream goes to the
shard that already holds it (a --resume after a shard was added), else to its shard by the hash of its id
(protocol/SPEC.md, "Shards"); the output is the same as through one daemon. A shard that does not answer while
the stream could be on it stops the replay before anything is sent, naming the shard.
"""
from __future__ import annotations

import argparse
import signal
import sys
import time

IDLE_HINT = "the daemon's idle timeout ([limits] stream_idle_timeout, 60 s unless configured) closes it"
CLOSE_WAIT_S = 5.0      # on Ctrl-C / SIGTERM: how long to wait for the daemon's `closed`


class _Interrupted(BaseException):
    """Raised by the signal handler wherever the replay is. A BaseException, as KeyboardInterrupt is, so that
    no `except Exception` on the way (a decoder turning any failure into MALFORMED) can swallow it."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_interrupted(signum, _frame):
    raise _Interrupted(signum)


def _already_open(stream: str, why: str) -> str:
    return (f"stream {stream} {why}: run the same command with --resume to continue it, choose another --stream, "
            f"close it with `actseg streams close {stream}` (--control ENDPOINT), or wait until {IDLE_HINT}")


def _fail(message: str) -> int:
    print(f"actseg replay: {message}", file=sys.stderr)
    return 1


def run(args) -> int:
    from actseg.client.cli.model_options import model_settings
    from actseg.client.replay_input import default_stream_name, load_replay_input

    from actseg.client.cli.shard_options import ShardOptionError, shards_from_args
    one_of = "give one of --to ENDPOINT, --shards TEXT or --local"
    if args.local and (args.to is not None or args.shards is not None):
        return _fail(one_of)
    try:
        shards = None if args.local else shards_from_args(args, "to")
    except ShardOptionError as exc:
        return _fail(str(exc))
    if shards is not None:
        args.to = shards                      # RigPublisher takes a ShardSet where it takes an endpoint
    if args.to is None and not args.local:
        return _fail(one_of)
    if args.local and not args.jsonl:
        return _fail("--local needs --jsonl OUT (use - for stdout)")
    if args.batch < 1:
        return _fail("--batch must be >= 1")
    try:
        from actseg.client.cli.reading_options import reading_kwargs
        inp = load_replay_input(args.input, channels=args.channels, fps=args.fps,
                                **reading_kwargs(args, "actseg replay"))
    except (OSError, ValueError, KeyError) as exc:
        return _fail(str(exc))
    if inp.X.shape[0] == 0:
        return _fail(f"{args.input}: no frames")
    stream = args.stream or default_stream_name(args.input)
    settings = model_settings(args)
    settings["granularity"] = args.granularity
    if args.profile is not None:
        try:
            inp, settings = _apply_profile(args, inp, settings)
        except ValueError as exc:
            return _fail(str(exc))
    if inp.settings:   # a recorded session: unless overridden, replay with the settings it was recorded with
        recorded = dict(inp.settings)
        if recorded.get("calibrate"):   # it started on a preset and calibrated itself: so does the replay
            for key in ("order", "noise_sd", "coef_var", "nu", "hazard"):
                recorded.pop(key, None)
        for key in list(settings) + ["calibrate"]:
            if settings.get(key) is None and recorded.get(key) is not None:
                settings[key] = recorded[key]
        if isinstance(settings.get("noise_sd"), list):
            import numpy as np
            settings["noise_sd"] = np.asarray(settings["noise_sd"], dtype=float)
    if args.local:
        return _run_local(args, inp, stream, settings)
    return _run_remote(args, inp, stream, settings)


def _apply_profile(args, inp, settings):
    """--profile: the profile's settings fill every option not given explicitly; an input at an integer multiple
    of the profile's rate is analysed at it (the stream's decimation; frames are still sent as they are)."""
    from actseg.service.calibration import find_profile

    profile = find_profile(args.profile)
    if args.granularity is not None and profile.granularity != args.granularity:
        raise ValueError(f"the profile is for {profile.granularity}, not {args.granularity}")
    k, message = profile.check_rate(inp.dt)
    if k == 0:
        raise ValueError(message)
    if settings.get("decimation") is None:
        settings["decimation"] = k
    if message and not args.quiet:
        print(f"actseg replay: note: {message}", file=sys.stderr)
    if profile.velocity_prec != 1.0 and not args.quiet:
        print("actseg replay: warning: the protocol has no velocity_prec setting yet; the profile's zero-velocity "
              "prior is not applied", file=sys.stderr)
    from_profile = profile.stream_settings(inp.dims, inp.dt * settings["decimation"])
    for key in settings:
        if settings[key] is None and getattr(from_profile, key) is not None:
            settings[key] = getattr(from_profile, key)
    return inp, settings


def _run_local(args, inp, stream, settings) -> int:
    from actseg.client.jsonl import JsonlWriter
    from actseg.client.local_replay import replay_local
    from actseg.service.stream.session import SessionError

    writer = JsonlWriter(args.jsonl)
    t0 = time.perf_counter()
    lines = 0
    try:
        for msg in replay_local(inp, stream, settings, args.batch, args.all_lags):
            lines += writer.write(msg)
    except SessionError as exc:
        return _fail(exc.message)
    finally:
        writer.close()
    if not args.quiet:
        print(f"actseg replay: {inp.X.shape[0]} frames of {inp.source} in {time.perf_counter() - t0:.2f} s "
              f"(local), {lines} lines -> {args.jsonl}", file=sys.stderr)
    return 0


class _Progress:
    """Frames sent / total and seconds of the recording, on stderr, only when stderr is a terminal (a rich bar,
    as `segment` shows); nothing in a pipe or a log, nor with --quiet."""

    def __init__(self, total: int, dt: float, enabled: bool, file=None):
        self.total, self.dt = total, dt
        self.bar = None
        file = file if file is not None else sys.stderr
        if not enabled:
            return
        try:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
        except ImportError:
            return
        console = Console(file=file)
        if not console.is_terminal:
            return
        self.bar = Progress(TextColumn("replaying"), BarColumn(), MofNCompleteColumn(), TextColumn("frames"),
                            TextColumn("{task.fields[seconds]}"), TimeElapsedColumn(), console=console,
                            transient=True)
        self.task = self.bar.add_task("replay", total=total, seconds=self._seconds(0))

    def _seconds(self, sent: int) -> str:
        return f"{sent * self.dt:.1f} / {self.total * self.dt:.1f} s"

    def __enter__(self):
        if self.bar is not None:
            self.bar.start()
        return self

    def update(self, sent: int) -> None:
        if self.bar is not None:
            self.bar.update(self.task, completed=sent, seconds=self._seconds(sent))

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.stop()
        return False


def _run_remote(args, inp, stream, settings) -> int:
    """Interrupts (SIGINT, SIGTERM) raise _Interrupted wherever the replay is; it ends in _interrupted()."""
    handlers = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            handlers[sig] = signal.signal(sig, _raise_interrupted)
    except ValueError:      # not the main thread: no handlers (a test calling run() from a thread)
        pass
    try:
        return _replay_remote(args, inp, stream, settings)
    finally:
        for sig, old in handlers.items():
            signal.signal(sig, old)


def _replay_remote(args, inp, stream, settings) -> int:
    from actseg.client.errors import DaemonError, DaemonTimeout, ShardConflict
    from actseg.client.replay_input import batches
    from actseg.client.curve import context_from_args
    from actseg.client.rig import RigPublisher
    from actseg.protocol import ErrorCode

    speed = args.speed
    rel = inp.timestamps - inp.timestamps[0]
    sent = skipped = 0
    t0 = time.perf_counter()
    ctx = context_from_args(args)              # Curve keys given: an encrypted, authenticated connection
    rig = RigPublisher(args.to, timeout=args.timeout, context=ctx)
    opened = None
    try:
        try:
            try:
                opened = rig.open(stream, inp.dims, inp.dt, inp.channels, all_lags=args.all_lags,
                                  first_counter=inp.first_counter, **settings)
            except DaemonError as exc:
                if exc.code == ErrorCode.STREAM_EXISTS and not isinstance(exc, ShardConflict):
                    return _fail(_already_open(stream, "is already open on the daemon with other settings")
                                 .replace("run the same command with --resume to continue it, ", ""))
                raise
            if opened.resumed and not args.resume:
                return _fail(_already_open(stream, f"is already open on the daemon (next counter "
                                                   f"{opened.next_counter})"))
            if opened.resumed:
                skipped = min(inp.X.shape[0], max(0, opened.next_counter - inp.first_counter))
            start = time.monotonic() - (rel[skipped] / speed if speed is not None and skipped < len(rel) else 0)
            with _Progress(inp.X.shape[0], inp.dt, enabled=not args.quiet) as progress:
                for counter, ts, X, i0, i1 in batches(inp, args.batch):
                    if i1 <= skipped:
                        continue
                    if i0 < skipped:             # the daemon has the first frames of this batch
                        ts, X = ts[skipped - i0:], X[skipped - i0:]
                    if speed is not None:
                        due = start + rel[i1 - 1] / speed
                        delay = due - time.monotonic()
                        if delay > 0:
                            time.sleep(delay)
                    rig.send_batch(stream, X, ts)
                    sent += X.shape[0]
                    progress.update(skipped + sent)
            closed = rig.close_stream(stream)
        except (DaemonError, DaemonTimeout) as exc:
            return _fail(str(exc))
        except _Interrupted as exc:
            return _interrupted(args, rig, stream, opened, exc.signum, skipped + sent)
    finally:
        rig.close()
        if ctx is not None:
            ctx.term()
    if not args.quiet:
        elapsed = time.perf_counter() - t0
        resumed = f" (resumed at frame {skipped})" if opened.resumed else ""
        print(f"actseg replay: {sent} frames of {inp.source} -> {rig.endpoint} stream {stream}{resumed} in "
              f"{elapsed:.2f} s ({sent / max(elapsed, 1e-9):.0f} frames/s); daemon absorbed {closed.frames}",
              file=sys.stderr)
    return 0


def _interrupted(args, rig, stream, opened, signum, frames) -> int:
    """Ctrl-C / SIGTERM: close the stream (or, with --resume, leave it open), say so in one line, exit 128+N.
    Another signal meanwhile gives up waiting."""
    from actseg.client.errors import DaemonError, DaemonTimeout

    code = 128 + signum
    name = signal.Signals(signum).name
    where = f"after {frames} frames"
    try:
        if args.resume and opened is not None:
            try:
                rig.flush(stream, timeout=2.0)   # so that the daemon's next counter is where this one stopped
            except (DaemonError, DaemonTimeout):
                pass
            print(f"actseg replay: {name}: stopped {where}; stream {stream} left open on the daemon: the same "
                  f"command with --resume continues it (or `actseg streams close {stream}`)", file=sys.stderr)
            return code
        try:
            closed = rig.close_stream(stream, timeout=CLOSE_WAIT_S, flush=False)
        except DaemonError as exc:
            print(f"actseg replay: {name}: stopped {where}; closing stream {stream}: {exc}", file=sys.stderr)
            return code
        except DaemonTimeout:
            print(f"actseg replay: {name}: stopped {where}; the daemon did not confirm closing stream {stream} "
                  f"within {CLOSE_WAIT_S:g} s: if it is still open, `actseg streams close {stream}` closes it, or "
                  f"{IDLE_HINT}", file=sys.stderr)
            return code
        print(f"actseg replay: {name}: stopped {where}; stream {stream} closed (the daemon absorbed "
              f"{closed.frames} frames)", file=sys.stderr)
        return code
    except _Interrupted:
        print(f"actseg replay: {name}: stopped {where}; interrupted again: stream {stream} may be left open "
              f"(`actseg streams close {stream}`, or {IDLE_HINT})", file=sys.stderr)
        return code


def add_parser(subparsers) -> None:
    from actseg.client.cli.model_options import add_model_options, replay_speed

    p = subparsers.add_parser("replay", help="replay a recorded session through the daemon or locally",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="INPUT", help="recorded session (.npz) or capture file")
    where = p.add_argument_group("destination")
    where.add_argument("--to", metavar="ENDPOINT", default=None, help="the daemon's ingest endpoint")
    from actseg.client.cli.shard_options import add_shards_option
    add_shards_option(where, "the stream goes to the shard that holds it, else to its hashed shard")
    where.add_argument("--local", action="store_true", help="run the engine in-process instead (needs --jsonl)")
    where.add_argument("--jsonl", metavar="OUT", default=None, help="with --local: write JSON lines here (- = stdout)")
    p.add_argument("--stream", metavar="NAME", default=None, help="stream id (default: the input's file name)")
    p.add_argument("--resume", action="store_true",
                   help="with --to: continue a stream left open on the daemon from its next counter (and leave it "
                        "open on Ctrl-C / SIGTERM, so that the same command with --resume continues it)")
    p.add_argument("--speed", type=replay_speed, default=1.0, metavar="FACTOR|max",
                   help="1.0 = real time (default), 2 = twice as fast, max = as fast as possible")
    p.add_argument("--batch", type=int, default=1, metavar="N",
                   help="frames per message (default 1; a local replay gives the same sequence numbers only with "
                        "the same --batch)")
    p.add_argument("--all-lags", action="store_true", help="ask for q_t(0..D) in every update, not only q_t(D)")
    p.add_argument("--channels", metavar="SPEC", default=None,
                   help="channel selection: names, globs or presets (see actseg channels)")
    p.add_argument("--fps", type=float, default=None, help="frame-rate override")
    from actseg.client.cli.reading_options import add_reading_options
    add_reading_options(p)
    p.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the daemon (default 30)")
    from actseg.client.curve import add_curve_arguments
    add_curve_arguments(p)
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (shown on stderr only when it is a terminal) and no summary on stderr")
    add_model_options(p)
    g = p.add_argument_group("profiles (see actseg calibrate)")
    g.add_argument("--profile", metavar="FILE|NAME", default=None,
                   help="take the model settings from a profile (options given explicitly still win)")
    g.add_argument("--granularity", choices=("movements", "activities"), default=None,
                   help="what a segment is (default movements); without model options or --profile the stream "
                        "starts on this level's preset and calibrates itself on its first seconds, as a live rig's "
                        "stream does")
    p.set_defaults(func=run)
