#!/usr/bin/env python3
"""Soak: many streams at 120 Hz through one daemon for minutes, with a slow subscriber and a daemon crash.

    .venv/bin/python bench/bench_soak.py                          # 24 streams, 2 minutes, kill -9 at half time
    .venv/bin/python bench/bench_soak.py --duration 30 --streams 16 --json bench/results/soak.json

Processes on loopback: `actseg serve` (checkpoints in a temporary --state-dir), one rig process driving
--streams RigPublishers at --rate frames/s each (one frame per message, timestamps = send time), and this
process with two subscribers: a *fast* one that reads everything (reconnect interval 10 ms) and a *slow* one
(RCVHWM 100) that stalls for --stall seconds at a time, then drains its queue: it is meant to lose messages. At --restart-at (fraction of the duration)
the daemon is killed with SIGKILL and started again on the same endpoints and state directory; the rigs do
nothing special: RigPublisher re-opens and re-sends what no checkpoint covered.

Reported: frames sent and processed (every stream closed with all its frames), updates and events published
(daemon metrics, both daemons) and received, what the fast subscriber lost (frames without an update; expected 0),
whether every received q equals the engine's on the same frames (--verify), the slow subscriber's sequence
gaps, end-to-end latency (rig send -> fast subscriber), daemon RSS at start, before the kill, after the restart
and at the end, and the rig process's unacknowledged-frame high-water mark. Not run by the tests.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

DT = 1 / 120


def motion(T: int, dims: int, seed: int) -> np.ndarray:
    """Piecewise-smooth joint angles, a new segment every 0.7-1.3 s."""
    rng = np.random.default_rng(seed)
    X = np.zeros((T, dims))
    t = np.arange(T) * DT
    start = 0
    while start < T:
        n = int(rng.integers(80, 160))
        seg = slice(start, min(T, start + n))
        tt = t[seg] - t[start]
        X[seg] = rng.normal(size=dims) * 0.5 + np.outer(tt, rng.normal(size=dims))
        start += n
    return X + rng.normal(scale=0.01, size=X.shape)


def stream_names(n: int) -> list[str]:
    return [f"soak-{i:03d}" for i in range(n)]


# -------------------------------------------------------------------------------------------- rig process
def run_rigs(ingest: str, args_dict: dict, frames_total: int, out) -> None:
    from actseg.client.rig import RigPublisher

    a = argparse.Namespace(**args_dict)
    names = stream_names(a.streams)
    data = {s: motion(frames_total, a.dims, seed=i) for i, s in enumerate(names)}
    rigs = {s: RigPublisher(ingest, timeout=60) for s in names}
    for s, rig in rigs.items():
        rig.open(s, a.dims, DT, lag=a.lag, max_hypotheses=a.max_hypotheses)
    out.put(("opened", time.time()))
    t0 = time.monotonic()
    max_unacked, late = 0, 0.0
    errors = []
    for t in range(frames_total):
        due = t0 + t / a.rate
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            late = max(late, -delay)
        for s, rig in rigs.items():
            try:
                rig.send(s, data[s][t], ts=time.time())
            except Exception as exc:     # reported, not hidden
                errors.append(f"{s} frame {t}: {type(exc).__name__}: {exc}")
        if t % 120 == 0:
            max_unacked = max(max_unacked, max(r.unacked_frames(s) for s, r in rigs.items()))
    closed = {}
    for s, rig in rigs.items():
        try:
            closed[s] = rig.close_stream(s, timeout=120).frames
        except Exception as exc:
            errors.append(f"{s} close: {type(exc).__name__}: {exc}")
        rig.close()
    out.put(("done", {"closed": closed, "max_unacked": max_unacked, "errors": errors[:20],
                      "error_count": len(errors), "max_late_s": late,
                      "sent": frames_total * len(names)}))


# ------------------------------------------------------------------------------------------- subscribers
class Collector(threading.Thread):
    def __init__(self, endpoint, names, slow: bool, stall: float = 10.0):
        super().__init__(daemon=True)
        import zmq
        from actseg.client.subscriber import Subscriber
        self.ctx = zmq.Context()
        self.ctx.setsockopt(zmq.RECONNECT_IVL, 10)
        self.sub = Subscriber(endpoint, names, context=self.ctx, rcvhwm=100 if slow else 0, report_gaps=True)
        self.slow, self.stall = slow, stall
        self.next_stall = time.monotonic() + stall
        self.q: dict[str, dict[int, float]] = {s: {} for s in names}
        self.events: dict[str, set] = {s: set() for s in names}
        self.closed: set = set()
        self.lags: list[float] = []
        self.gaps = 0
        self.lost_msgs = 0
        self.messages = 0
        self.stop = threading.Event()

    def run(self):
        from actseg.client.subscriber import SequenceGap
        from actseg.protocol import Boundary, StreamClosed, Update
        while not self.stop.is_set():
            m = self.sub.recv(timeout=0.2)
            if m is None:
                continue
            self.messages += 1
            if isinstance(m, SequenceGap):
                self.gaps += 1
                self.lost_msgs += m.lost
            elif isinstance(m, Update):
                now = time.time()
                q = self.q[m.stream]
                for i, v in enumerate(m.p.tolist()):
                    q.setdefault(m.frame + i, v)
                ts = m.ts[~np.isnan(m.ts)]
                if not self.slow and ts.size:
                    self.lags.extend(zip(ts.tolist(), (now - ts).tolist()))
            elif isinstance(m, Boundary):
                self.events[m.stream].add((m.id, m.revision))
            elif isinstance(m, StreamClosed):
                self.closed.add(m.stream)
            if self.slow and time.monotonic() >= self.next_stall:
                self.stop.wait(self.stall)             # stuck: the daemon's queue for us overflows
                self.next_stall = time.monotonic() + self.stall

    def close(self):
        self.stop.set()
        self.join(5)
        self.sub.close()
        self.ctx.term()


def rss_kib(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def metric_sum(daemon, name, labels=""):
    try:
        return daemon.metric(name, labels)
    except Exception:
        return float("nan")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--streams", type=int, default=24)
    p.add_argument("--duration", type=float, default=120.0, help="seconds of streaming (default 120)")
    p.add_argument("--rate", type=float, default=120.0, help="frames per second per stream (default 120)")
    p.add_argument("--dims", type=int, default=30)
    p.add_argument("--lag", type=int, default=30)
    p.add_argument("--max-hypotheses", type=int, default=64)
    p.add_argument("--restart-at", type=float, default=0.5, help="fraction of the duration (negative: no restart)")
    p.add_argument("--checkpoint-frames", type=int, default=600)
    p.add_argument("--checkpoint-seconds", type=float, default=5.0)
    p.add_argument("--stall", type=float, default=10.0, help="the slow subscriber's stalls, seconds")
    p.add_argument("--no-verify", action="store_true",
                   help="skip recomputing every stream with the daemon's pipeline in-process")
    p.add_argument("--json", metavar="OUT", default=None)
    args = p.parse_args(argv)

    import tempfile

    from actseg.client.daemon_process import DaemonProcess, free_port

    names = stream_names(args.streams)
    frames_total = int(round(args.duration * args.rate))
    state = tempfile.TemporaryDirectory(prefix="actseg-soak-")
    eps = {n: f"tcp://127.0.0.1:{free_port()}" for n in ("ingest", "publish", "control")}
    dargs = [x for n, ep in eps.items() for x in (f"--{n}", ep)] + ["--state-dir", state.name]
    cfg = {"checkpoint": {"every_frames": args.checkpoint_frames, "every_seconds": args.checkpoint_seconds},
           "limits": {"max_streams": max(256, args.streams)}, "heartbeat": {"interval": 0.2}}
    daemons = [DaemonProcess(cfg, args=dargs).start()]
    fast, slow = Collector(eps["publish"], names, slow=False), Collector(eps["publish"], names, slow=True, stall=args.stall)
    for c in (fast, slow):          # subscribed before anything is published (then the socket is the thread's)
        if not c.sub.wait_ready(10):
            raise SystemExit("bench_soak: no daemon heartbeat")
        c.start()
    out = mp.get_context("spawn").Queue()
    rigs = mp.get_context("spawn").Process(target=run_rigs, args=(eps["ingest"], vars(args), frames_total, out))
    rigs.start()
    kind, _ = out.get(timeout=120)
    assert kind == "opened"
    t_start = time.monotonic()
    rss = {"start": rss_kib(daemons[0].pid)}
    published = {"update": 0.0, "boundary": 0.0}
    restart_info = None
    if args.restart_at >= 0:
        time.sleep(max(0.0, args.duration * args.restart_at))
        rss["before_kill"] = rss_kib(daemons[0].pid)
        for k in published:
            published[k] += metric_sum(daemons[0], "actseg_published_messages_total", f'type="{k}"')
        t_kill = time.monotonic()
        t_kill_wall = time.time()
        daemons[0].kill()
        daemons.append(DaemonProcess(cfg, args=dargs).start())
        restart_info = {"at_s": t_kill - t_start, "down_s": time.monotonic() - t_kill,
                        "restored": len(daemons[-1].ready["restored_streams"])}
        time.sleep(2.0)
        rss["after_restart"] = rss_kib(daemons[-1].pid)
    kind, result = out.get(timeout=args.duration * 3 + 300)
    rigs.join(30)
    time.sleep(1.0)
    d = daemons[-1]
    rss["end"] = rss_kib(d.pid)
    for k in published:
        published[k] += metric_sum(d, "actseg_published_messages_total", f'type="{k}"')
    dropped = {r: metric_sum(d, "actseg_frames_dropped_total", f'reason="{r}"')
               for r in ("duplicate", "late", "invalid", "publish_hwm", "unknown_stream")}
    checkpoints = metric_sum(d, "actseg_checkpoints_total")
    d.stop()
    for c in (fast, slow):
        c.close()

    lost = {s: frames_total - sum(1 for t in fast.q[s] if t < frames_total) for s in names}
    mismatched = events_expected = events_lost = None
    if not args.no_verify:       # the daemon's own per-stream pipeline, in-process, one frame per message
        from actseg.protocol import Boundary, Frames, StreamSettings, Update
        from actseg.service.daemon.config import Limits, ModelDefaults
        from actseg.service.stream.session import StreamSession
        from actseg.service.stream.settings import resolve_settings
        mismatched = events_expected = events_lost = 0
        for i, s in enumerate(names):
            X = motion(frames_total, args.dims, seed=i)
            requested = StreamSettings(args.dims, DT, lag=args.lag, max_hypotheses=args.max_hypotheses)
            session = StreamSession(s, resolve_settings(requested, ModelDefaults(), Limits()), Limits())
            want_q, want_events = {}, set()
            for t in range(frames_total):
                for m in session.process(Frames(s, t, np.array([t * DT]), X[t:t + 1])).published:
                    if isinstance(m, Update):
                        want_q[m.frame] = float(m.p[0])
                    elif isinstance(m, Boundary):
                        want_events.add((m.id, m.revision))
            for m in session.close("close"):
                if isinstance(m, Boundary):
                    want_events.add((m.id, m.revision))
            mismatched += sum(1 for t, v in fast.q[s].items() if v != want_q.get(t))
            events_expected += len(want_events)
            events_lost += len(want_events - fast.events[s])
    pairs = np.array(fast.lags) if fast.lags else np.zeros((0, 2))
    lags = pairs[:, 1] * 1e3
    if restart_info is not None:       # frames sent from 1 s before the kill to 5 s after the restart
        quiet = (pairs[:, 0] < t_kill_wall - 1) | (pairs[:, 0] > t_kill_wall + restart_info["down_s"] + 5)
    else:
        quiet = np.ones(len(lags), bool)
    report = {
        "streams": args.streams, "rate_hz": args.rate, "duration_s": args.duration, "dims": args.dims,
        "max_hypotheses": args.max_hypotheses, "lag": args.lag,
        "frames_sent": result["sent"], "frames_processed": int(sum(result["closed"].values())),
        "streams_closed_complete": sum(1 for s in names if result["closed"].get(s) == frames_total),
        "rig_errors": result["error_count"], "rig_error_examples": result["errors"][:3],
        "rig_max_unacked": result["max_unacked"], "rig_max_late_s": round(result["max_late_s"], 3),
        "updates_published": published["update"], "events_published": published["boundary"],
        "fast_updates_frames": int(sum(len(v) for v in fast.q.values())),
        "fast_events_received": int(sum(len(v) for v in fast.events.values())),
        "fast_frames_lost": int(sum(lost.values())), "fast_gaps": fast.gaps, "fast_lost_messages": fast.lost_msgs,
        "fast_closed": len(fast.closed), "q_mismatches": mismatched,
        "events_expected": events_expected, "events_lost": events_lost,
        "slow_messages": slow.messages, "slow_gaps": slow.gaps, "slow_lost_messages": slow.lost_msgs,
        "latency_ms": {k: round(float(np.percentile(lags, q)), 2) for k, q in (("p50", 50), ("p99", 99))}
        if lags.size else {}, "latency_max_ms": round(float(lags.max()), 1) if lags.size else None,
        "latency_ms_outside_restart": {k: round(float(np.percentile(lags[quiet], q)), 2)
                                       for k, q in (("p50", 50), ("p99", 99), ("max", 100))}
        if quiet.any() else {},
        "daemon_rss_kib": rss, "restart": restart_info, "frames_dropped_after_restart": dropped,
        "checkpoints_after_restart": checkpoints,
    }
    w = max(len(k) for k in report)
    print(f"soak: {args.streams} streams x {args.rate:g} Hz x {args.duration:g} s, L={args.dims}, "
          f"R={args.max_hypotheses}, lag {args.lag}; load average {os.getloadavg()[0]:.2f}")
    for k, v in report.items():
        print(f"  {k:<{w}}  {v}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    state.cleanup()
    ok = (report["frames_processed"] == report["frames_sent"] and report["fast_frames_lost"] == 0
          and not report["rig_errors"] and (mismatched in (None, 0)) and (events_lost in (None, 0)))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
