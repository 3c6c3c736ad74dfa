"""Run the demo: daemon subprocess, paced replay of the bundled recording, live output, clean shutdown.

The pacing clock starts once the daemon has answered the first batch with an update: on a fresh install that
first batch waits for numba to compile the engine (about 10-15 s, once; the compiled code is cached on disk),
and starting the clock afterwards keeps the replay at the asked speed instead of sending a burst.
"""
from __future__ import annotations

import signal
import time
from dataclasses import dataclass

from actseg.client.demo.collector import StreamResults


class DemoError(RuntimeError):
    pass


@dataclass
class DemoRun:
    results: StreamResults
    inp: object                 # the ReplayInput replayed
    stream: str
    daemon_pid: int
    daemon_exit: int
    replay_seconds: float       # wall time from the first update to the stream's close
    speed: float | None


def _pump(sub, results, display, until: float) -> None:
    """Deliver published messages until the monotonic time `until` (at least one short poll)."""
    while True:
        left = until - time.monotonic()
        # Subscriber.recv(timeout=0) returns without reading the socket, so poll for at least a millisecond.
        msg = sub.recv(timeout=max(0.001, left))
        if msg is not None:
            results.apply(msg)
            display.message(msg)
        elif left <= 0:
            return


def _wait_for(sub, results, display, done, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            raise DemoError(f"gave up waiting {timeout:g} s for {what}")
        _pump(sub, results, display, time.monotonic() + 0.05)
        display.progress(display.sent)


class _Terminated(Exception):
    pass


def _raise_terminated(signum, frame):
    raise _Terminated(signal.Signals(signum).name)


def run_demo(display, inp, stream: str, settings: dict, speed: float | None, *, batch: int | None = None,
             engine_timeout: float = 180.0, daemon_config: dict | None = None) -> DemoRun:
    """Replay `inp` through a fresh daemon; `display` shows progress. Always stops the daemon before returning
    (also on errors, Ctrl-C and SIGTERM/SIGHUP, which are turned into exceptions here)."""
    from actseg.client.daemon_process import DaemonProcess
    from actseg.client.replay_input import batches
    from actseg.client.rig import RigPublisher
    from actseg.client.subscriber import Subscriber

    if batch is None:   # about 20 ms of wall time per message at this speed; 2 s of data per message at max
        batch = 240 if speed is None else max(1, int(round(0.02 * speed / inp.dt)))
    results = StreamResults(inp.X.shape[0], inp.dt)
    display.results = results
    previous = {s: signal.signal(s, _raise_terminated) for s in (signal.SIGTERM, signal.SIGHUP)}
    # the demo's stream waits for its calibration however long the fit takes on this machine, so that what it shows
    # does not depend on the load (a live daemon waits at most [calibration] max_hold_s)
    daemon = DaemonProcess(config=daemon_config or {"heartbeat": {"interval": 0.2}, "calibration": {"max_hold_s": 60.0}},
                           metrics=False)
    rig = sub = None
    try:
        display.status("starting the daemon")
        daemon.start()
        display.note(f"daemon pid {daemon.pid}: ingest {daemon.ingest}, publish {daemon.publish}")
        sub = Subscriber(daemon.publish, [stream], control=daemon.control)
        if not sub.wait_ready(10.0):
            raise DemoError("no heartbeat from the daemon's publish socket within 10 s")
        rig = RigPublisher(daemon.ingest, timeout=engine_timeout)
        rig.open(stream, inp.dims, inp.dt, inp.channels, **settings)

        blocks = list(batches(inp, batch))
        rel = inp.timestamps - inp.timestamps[0]
        counter, ts, X, _i0, i1 = blocks[0]
        display.status("compiling the engine (first run only)")
        rig.send_batch(stream, X, ts)
        display.progress(i1)
        _wait_for(sub, results, display, lambda: results.frames_published > 0, engine_timeout,
                  "the first update (engine start)")
        display.status("replaying" if speed is None else f"replaying at {speed:g}x")
        started = time.monotonic()
        t_first = rel[i1 - 1]
        for counter, ts, X, _i0, i1 in blocks[1:]:
            if speed is not None:
                _pump(sub, results, display, started + (rel[i1 - 1] - t_first) / speed)
            rig.send_batch(stream, X, ts)
            display.progress(i1)
        display.status("closing the stream")
        closed = rig.close_stream(stream, timeout=engine_timeout)
        _wait_for(sub, results, display, lambda: results.closed is not None, 30.0, "stream_closed")
        replay_seconds = time.monotonic() - started
        display.progress(closed.frames, force=True)
        display.status("done")
    finally:
        if rig is not None:
            rig.close()
        if sub is not None:
            sub.close()
        code = daemon.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return DemoRun(results, inp, stream, daemon.pid, code, replay_seconds, speed)
