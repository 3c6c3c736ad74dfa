#!/usr/bin/env python3
"""Streaming-service benchmark: real `actseg serve`, rig and subscriber processes on loopback.

    .venv/bin/python bench/bench_service.py                       # full run (a few minutes)
    .venv/bin/python bench/bench_service.py --quick               # shorter runs, fewer stream counts
    .venv/bin/python bench/bench_service.py --streams 10,50,80 --seconds 15
    .venv/bin/python bench/bench_service.py --streams 45,50 --seconds 20 --repeats 5 --only-streams

1. Codec and transport without the engine: the per-frame cost of encoding a `frames` message, sending it over a
   loopback DEALER -> ROUTER, receiving and decoding it (two processes, throughput-limited side reported), and the
   same for the publish path (`update`: encode, PUB -> SUB, decode).
2. The engine alone: OnlineSegmenter.run per frame at L = 30, order 3, R = max_hypotheses.
3. Streams sustained: K streams of L = 30 joint angles at 120 Hz each (phases spread over the frame period, as
   independent rigs would be), order 3, through one daemon; one subscriber process receives every update. A
   stream count is *sustained* when every frame sent was processed, no frame was dropped, no sequence gap was
   seen, every update arrived, and the p99 latency stayed within --p99-target (5 ms). Latency is from the rig's
   timestamp taken just before the send (time.time()) to the subscriber's receipt of the update (time.time(),
   same host clock). Near capacity the latency is not steady within a run: it switches between a light regime
   and a standing queue, so the table also gives the range of the p99 over each second of the run, and
   --repeats N runs every stream count N times: a count is sustained when it is in at least half of its runs.

Prints tables; not run by the test suite. The numbers depend on what else runs on the machine: the load average
is printed with them.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve()
sys.path.insert(0, str(HERE.parent))
from machine import cpu_model  # noqa: E402  (bench/machine.py)
from process_cpu import cpu_seconds  # noqa: E402  bench/process_cpu.py
from tables import table  # noqa: E402  bench/tables.py

L, ORDER, FPS = 30, 3, 120.0
WARMUP_FRAMES = 60          # latencies of each stream's first 0.5 s are not counted (frames are, for drops)
STAGES = ("recv", "decode", "admit", "engine", "events", "encode", "publish", "ack")   # the daemon's pipeline


def motion(T: int, seed: int) -> np.ndarray:
    """Piecewise-smooth joint angles with a new segment every ~1 s."""
    rng = np.random.default_rng(seed)
    X = np.zeros((T, L))
    t = np.arange(T) / FPS
    start = 0
    while start < T:
        n = int(rng.integers(80, 160))
        seg = slice(start, min(T, start + n))
        tt = t[seg] - t[start]
        X[seg] = rng.normal(size=L) * 0.5 + np.outer(tt, rng.normal(size=L)) + np.outer(tt ** 2, rng.normal(size=L))
        start += n
    return X + rng.normal(scale=0.01, size=X.shape)


# ----------------------------------------------------------------------------------------------- child roles
def role_codec_sender(endpoint: str, n_msgs: int, batch: int) -> None:
    import zmq
    from actseg.client.rig import ZERO_COPY_MIN_BYTES
    from actseg.protocol.codec import encode_frames
    ctx = zmq.Context()
    s = ctx.socket(zmq.DEALER)
    s.setsockopt(zmq.SNDHWM, 100_000)
    s.connect(endpoint)
    X = motion(batch, 0)
    ts = np.zeros(batch)
    t0 = time.perf_counter()
    for i in range(n_msgs):
        data = encode_frames("bench", i * batch, ts, X)
        s.send(data, copy=len(data) < ZERO_COPY_MIN_BYTES)    # as RigPublisher sends
    elapsed = time.perf_counter() - t0
    s.send(b"done")
    print(json.dumps({"send_s": elapsed}), flush=True)
    s.close(linger=5000)
    ctx.term()


def role_pub_sender(endpoint: str, n_msgs: int, batch: int) -> None:
    import zmq
    from actseg.protocol.codec import encode_update
    ctx = zmq.Context()
    s = ctx.socket(zmq.PUB)
    s.setsockopt(zmq.SNDHWM, 0)
    s.bind(endpoint)
    time.sleep(1.0)        # slow joiner
    p, ts = np.random.default_rng(0).random(batch), np.zeros(batch)
    t0 = time.perf_counter()
    more = zmq.SNDMORE | zmq.NOBLOCK
    for i in range(n_msgs):
        data = encode_update("bench", 1, i, i * batch, 30, p, ts)
        s.send(b"bench", more)                                  # as the daemon publishes (_flush_outbox)
        s.send(data, zmq.NOBLOCK, copy=len(data) < 65536)
    elapsed = time.perf_counter() - t0
    s.send_multipart([b"bench", b"done"])
    print(json.dumps({"send_s": elapsed}), flush=True)
    s.close(linger=5000)
    ctx.term()


def role_rigs(ingest: str, streams: int, seconds: float, first: int, max_h: int, out: str) -> None:
    """K streams at 120 Hz with staggered phases; each frame's ts is the wall clock just before its send."""
    import zmq
    from actseg.client.rig import RigPublisher
    ctx = zmq.Context()
    rigs, names = [], []
    for k in range(streams):
        name = f"bench{first + k}"
        rig = RigPublisher(ingest, context=ctx, timeout=60)
        rig.open(name, L, 1 / FPS, order=ORDER, lag=30, max_hypotheses=max_h)
        rigs.append(rig)
        names.append(name)
    data = [motion(int(seconds * FPS) + 1, first + k) for k in range(streams)]
    n_frames = int(seconds * FPS)
    period = 1.0 / FPS
    phases = (np.arange(streams) / streams) * period
    print(json.dumps({"ready": True}), flush=True)
    sys.stdin.readline()              # go
    cpu_start = time.process_time()
    # every (frame, stream) has a due time; sleep to the next one, then send all that are due (no spinning:
    # the rig processes must not steal the cores the daemon runs on)
    start = time.monotonic() + 0.05
    due = (start + np.arange(n_frames)[:, None] * period + phases[None, :]).ravel()
    order = np.argsort(due, kind="stable")
    sent = 0
    late = 0.0
    j = 0
    total = due.size
    due_sorted, order = due[order].tolist(), order.tolist()     # plain floats and ints: cheaper per send
    while j < total:
        now = time.monotonic()
        nxt = due_sorted[j]
        if nxt > now:
            time.sleep(nxt - now)
            now = time.monotonic()
        while j < total and due_sorted[j] <= now:
            idx = order[j]
            i, k = divmod(idx, streams)
            late = max(late, now - due_sorted[j])
            rigs[k].send(names[k], data[k][i], ts=time.time())
            sent += 1
            j += 1
    for rig, name in zip(rigs, names):
        rig.close_stream(name, timeout=120)
        rig.close()
    ctx.term()
    Path(out).write_text(json.dumps({"sent": sent, "max_send_delay_s": late, "cpu_s": time.process_time() - cpu_start}))


def role_subscriber(publish: str, streams: int, first: int, out: str) -> None:
    from actseg.client.subscriber import Subscriber
    from actseg.protocol import StreamClosed, Update
    sub = Subscriber(publish, [f"bench{first + k}" for k in range(streams)], rcvhwm=0, report_gaps=True)
    sub.wait_ready(30)
    print(json.dumps({"ready": True}), flush=True)
    lat, updates, closed, gaps = [], 0, 0, 0
    received = []                               # receipt time of each latency sample (the per-second p99)
    cpu_start = None
    while closed < streams:
        m = sub.recv(timeout=120)
        if cpu_start is None:
            cpu_start = time.process_time()
        if m is None:
            break
        now = time.time()
        if isinstance(m, Update):
            updates += m.p.shape[0]
            if m.frame >= WARMUP_FRAMES:        # the first half second warms caches and the engine's dispatch
                lat.extend((now - m.ts).tolist())
                received.extend([now] * m.ts.shape[0])
        elif isinstance(m, StreamClosed):
            closed += 1
        elif getattr(m, "TYPE", "") == "gap":
            gaps += m.lost
    sub.close()
    np.save(out + ".npy", np.array([lat, received]))
    Path(out).write_text(json.dumps({"updates": updates, "gaps": gaps, "closed": closed,
                                     "cpu_s": time.process_time() - (cpu_start or 0.0)}))


# ----------------------------------------------------------------------------------------------- measurements
def codec_micro() -> list[tuple[str, float]]:
    import timeit
    from actseg.protocol import INGEST, PUBLISH, decode
    from actseg.protocol.codec import encode_frames, encode_update
    x, ts = motion(1, 0), np.zeros(1)
    fr = encode_frames("bench", 7, ts, x)
    up = encode_update("bench", 1, 7, 7, 30, np.array([0.5]), ts)
    n = 20000
    rows = []
    for label, stmt in [("encode frames (1 x 30)", lambda: encode_frames("bench", 7, ts, x)),
                        ("decode+validate frames (1 x 30)", lambda: decode(fr, INGEST)),
                        ("encode update (1 frame)", lambda: encode_update("bench", 1, 7, 7, 30, np.array([0.5]), ts)),
                        ("decode+validate update (1 frame)", lambda: decode(up, PUBLISH))]:
        rows.append((label, min(timeit.repeat(stmt, number=n, repeat=3)) / n * 1e6))
    return rows


def transport(kind: str, batch: int, n_msgs: int) -> dict:
    """Two processes: the sender encodes and sends n_msgs messages; here we receive and decode them."""
    import zmq
    from actseg.client.daemon_process import free_port
    from actseg.client.subscriber import recv_parts
    from actseg.protocol import INGEST, PUBLISH, decode
    port = free_port()
    endpoint = f"tcp://127.0.0.1:{port}"
    ctx = zmq.Context()
    if kind == "ingest":
        sock = ctx.socket(zmq.ROUTER)
        sock.setsockopt(zmq.RCVHWM, 100_000)
        sock.bind(endpoint)
        role, allowed = "codec-sender", INGEST
        receive = sock.recv_multipart          # as the daemon receives
    else:
        sock = ctx.socket(zmq.SUB)
        sock.setsockopt(zmq.RCVHWM, 0)
        sock.setsockopt(zmq.SUBSCRIBE, b"bench")
        sock.connect(endpoint)
        role, allowed = "pub-sender", PUBLISH
        receive = lambda: recv_parts(sock)      # noqa: E731  as Subscriber receives
    child = subprocess.Popen([sys.executable, str(HERE), "--role", role, "--endpoint", endpoint,
                              "--n", str(n_msgs), "--batch", str(batch)], stdout=subprocess.PIPE, text=True)
    got = 0
    t_first = None
    while True:
        frames = receive()
        if t_first is None:
            t_first = time.perf_counter()
        if frames[-1] == b"done":
            break
        decode(frames[-1], allowed)
        got += 1
    t_recv = time.perf_counter() - t_first
    send = json.loads(child.stdout.readline())["send_s"]
    child.wait()
    sock.close(linger=0)
    ctx.term()
    frames_total = got * batch
    return {"path": kind, "batch": batch, "messages": got,
            "send_us_per_frame": send / frames_total * 1e6, "recv_us_per_frame": t_recv / frames_total * 1e6}


def engine_cost(max_h: int) -> float:
    from actseg.service import GaussWishartPoly, OnlineSegmenter
    seg = OnlineSegmenter(GaussWishartPoly(dims=L, order=ORDER, dt=1 / FPS), hazard=1 / 120, lag=30,
                          max_hypotheses=max_h, on_nan="missing")
    X = motion(1200, 1)
    seg.run(X[:300])
    t0 = time.perf_counter()
    seg.run(X[300:])
    return (time.perf_counter() - t0) / 900 * 1e6


def engine_round_robin(streams: int, max_h: int, frames: int = 300) -> tuple[float, float]:
    """(us per frame, MB of engine state) when `streams` segmenters take one frame each in turn, as in the
    daemon: with enough streams their states no longer fit in cache and every frame is fetched from memory."""
    from actseg.service import GaussWishartPoly, OnlineSegmenter
    from actseg.protocol import StreamSettings
    from actseg.service.stream.settings import engine_bytes
    model = GaussWishartPoly(dims=L, order=ORDER, dt=1 / FPS)
    segs = [OnlineSegmenter(model, hazard=1 / 120, lag=30, max_hypotheses=max_h, on_nan="missing")
            for _ in range(streams)]
    data = [motion(400 + frames, k) for k in range(streams)]
    for seg, X in zip(segs, data):
        seg.run(X[:400])                       # past the ramp-up: max_hypotheses in use
    t0 = time.perf_counter()
    for i in range(400, 400 + frames):
        for seg, X in zip(segs, data):
            seg.run(X[i:i + 1])
    us = (time.perf_counter() - t0) / (frames * streams) * 1e6
    mb = streams * engine_bytes(StreamSettings(L, 1 / FPS, order=ORDER, max_hypotheses=max_h, lag=30)) / 2**20
    return us, mb


def streams_run(streams: int, seconds: float, max_h: int, rig_procs: int, tmp: Path, transport: str = "tcp") -> dict:
    from actseg.client.daemon_process import DaemonProcess
    cfg = {"limits": {"max_streams": max(256, streams), "publish_hwm": 0, "stream_idle_timeout": 0.0},
           "events": {"policy": os.environ.get("ACTSEG_BENCH_EVENT_POLICY", "detector")},
           "engine": {"workers": int(os.environ.get("ACTSEG_BENCH_ENGINE_WORKERS", "0"))},
           "heartbeat": {"interval": 0.2}, "log": {"level": "warning"}}
    if transport == "ipc":      # Unix domain sockets: the same machine without the TCP stack
        for name in ("ingest", "publish", "control"):
            cfg[name] = f"ipc://{tmp}/{name}-{streams}.sock"
    with DaemonProcess(cfg) as d:
        sub_out = tmp / f"sub{streams}.json"
        sub = subprocess.Popen([sys.executable, str(HERE), "--role", "subscriber", "--endpoint", d.publish,
                                "--streams", str(streams), "--first", "0", "--out", str(sub_out)],
                               stdout=subprocess.PIPE, text=True)
        assert json.loads(sub.stdout.readline())["ready"]
        rigs, outs = [], []
        per = [streams // rig_procs + (1 if i < streams % rig_procs else 0) for i in range(rig_procs)]
        first = 0
        for i, k in enumerate(per):
            if k == 0:
                continue
            out = tmp / f"rig{streams}_{i}.json"
            outs.append(out)
            rigs.append(subprocess.Popen([sys.executable, str(HERE), "--role", "rigs", "--endpoint", d.ingest,
                                          "--streams", str(k), "--first", str(first), "--seconds", str(seconds),
                                          "--max-hypotheses", str(max_h), "--out", str(out)],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True))
            first += k
        for r in rigs:
            assert json.loads(r.stdout.readline())["ready"]
        cpu0, t0 = cpu_seconds(d.pid), time.monotonic()
        for r in rigs:
            r.stdin.write("go\n")
            r.stdin.flush()
        for r in rigs:
            r.wait(timeout=seconds * 10 + 120)
        wall, cpu = time.monotonic() - t0, cpu_seconds(d.pid) - cpu0
        sub.wait(timeout=120)
        frames_in = d.metric("actseg_frames_in_total")
        dropped = sum(float(line.split()[-1]) for line in d.metrics_text().splitlines()
                      if line.startswith("actseg_frames_dropped_total{"))
        daemon_lat = d.metric("actseg_publish_latency_seconds_sum") / max(1.0, d.metric(
            "actseg_publish_latency_seconds_count"))
        # the engine's time per frame inside the daemon (threads contending for memory show here) and how many
        # messages each pipeline batch held (batches grow as the daemon falls behind)
        engine_us = d.metric("actseg_engine_seconds_total") / max(1.0, frames_in) * 1e6
        batch = d.metric("actseg_ingest_batch_messages_sum") / max(1.0, d.metric(
            "actseg_ingest_batch_messages_count"))
        # where the daemon's time goes: each pipeline stage's seconds per frames message received
        frames_msgs = max(1.0, d.metric("actseg_messages_in_total", 'type="frames"'))
        stages = {stage: d.metric("actseg_stage_seconds_total", f'stage="{stage}"') / frames_msgs * 1e6
                  for stage in STAGES}
    sent = sum(json.loads(o.read_text())["sent"] for o in outs)
    rig_cpu = sum(json.loads(o.read_text())["cpu_s"] for o in outs) / wall
    send_delay = max(json.loads(o.read_text())["max_send_delay_s"] for o in outs)
    s = json.loads(sub_out.read_text())
    lat, received = np.load(str(sub_out) + ".npy")
    lat = lat * 1e3
    second = np.floor(received - received.min()).astype(int) if lat.size else np.zeros(0, int)
    per_second = [float(np.percentile(lat[second == k], 99)) for k in np.unique(second)
                  if np.sum(second == k) >= 100]
    return {"streams": streams, "sent": sent, "processed": int(frames_in), "dropped": int(dropped),
            "updates": s["updates"], "gaps": s["gaps"],
            "p50_ms": float(np.percentile(lat, 50)) if lat.size else float("nan"),
            "p99_ms": float(np.percentile(lat, 99)) if lat.size else float("nan"),
            "max_ms": float(lat.max()) if lat.size else float("nan"),
            "p99_per_second_ms": (min(per_second), max(per_second)) if per_second else (float("nan"),) * 2,
            "daemon_cpu": cpu / wall, "rig_cpu": rig_cpu, "sub_cpu": s["cpu_s"] / wall, "daemon_mean_publish_ms": daemon_lat * 1e3, "rig_send_delay_ms": send_delay * 1e3,
            "engine_us": engine_us, "batch": batch, "stage_us": stages, "daemon_cpu_us": cpu / max(1, sent) * 1e6}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--role", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--batch", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--first", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--streams", default=None, help="stream counts to try, e.g. 10,25,50,75 (default)")
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds of 120 Hz frames per run (default 10)")
    ap.add_argument("--max-hypotheses", type=int, default=192,
                    help="engine hypotheses per stream (default 192, the daemon's default)")
    ap.add_argument("--rig-processes", type=int, default=1, help="rig client processes (default 1)")
    ap.add_argument("--p99-target", type=float, default=5.0, help="ms (default 5)")
    ap.add_argument("--transport", choices=("tcp", "ipc"), default="tcp",
                    help="tcp (127.0.0.1, default) or ipc (Unix domain sockets) between the processes")
    ap.add_argument("--quick", action="store_true", help="short runs: 4 s, streams 10,50")
    ap.add_argument("--repeats", type=int, default=1, help="runs per stream count (default 1)")
    ap.add_argument("--only-streams", action="store_true",
                    help="only the streams-through-one-daemon runs (no codec, transport or engine tables)")
    args = ap.parse_args()

    if args.role == "codec-sender":
        role_codec_sender(args.endpoint, args.n, args.batch)
        return 0
    if args.role == "pub-sender":
        role_pub_sender(args.endpoint, args.n, args.batch)
        return 0
    if args.role == "rigs":
        role_rigs(args.endpoint, int(args.streams), args.seconds, args.first, args.max_hypotheses, args.out)
        return 0
    if args.role == "subscriber":
        role_subscriber(args.endpoint, int(args.streams), args.first, args.out)
        return 0

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if args.quick:
        args.seconds = min(args.seconds, 4.0)
    counts = [int(c) for c in (args.streams or ("10,50" if args.quick else "10,25,50,75,100")).split(",")]
    print(f"# actseg service benchmark  ({cpu_model()}, cpus: {os.cpu_count()}, load average before: "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())})\n")

    if not args.only_streams:
        micro_tables(args)
    streams_tables(args, counts)
    return 0


def micro_tables(args) -> None:
    print("## Codec, in process (no sockets, no engine)\n")
    print(table(["operation", "us"], [(k, f"{v:.2f}") for k, v in codec_micro()]))
    print()
    print("## Codec + loopback transport, two processes, no engine (us per frame)\n")
    rows = []
    for kind in ("ingest", "publish"):
        for batch in (1, 8, 64):
            r = transport(kind, batch, 40000 // batch if batch > 1 else 40000)
            rows.append((r["path"], r["batch"], f"{r['send_us_per_frame']:.2f}", f"{r['recv_us_per_frame']:.2f}",
                         f"{max(r['send_us_per_frame'], r['recv_us_per_frame']):.2f}"))
    print(table(["path", "frames/msg", "encode+send", "recv+decode", "per frame (slower side)"], rows))
    print("\ningest = rig encode_frames -> DEALER -> ROUTER -> decode+validate; publish = daemon encode(update) -> PUB"
          " -> SUB -> decode+validate.\n")

    print(f"## Engine alone (L={L}, order {ORDER}, lag 30)\n")
    eng = engine_cost(args.max_hypotheses)
    print(table(["max_hypotheses", "us per frame", "frames/s one core", "120 Hz streams one core"],
                [(args.max_hypotheses, f"{eng:.1f}", f"{1e6 / eng:.0f}", f"{1e6 / eng / FPS:.1f}")]))
    print()
    print(f"Streams taking turns, one frame each (engine state of all of them against the cache):\n")
    rr = [(k, *engine_round_robin(k, args.max_hypotheses)) for k in ((1, 10) if args.quick else (1, 20, 30, 50))]
    print(table(["streams", "engine state MB", "us per frame"], [(k, f"{mb:.0f}", f"{us:.0f}") for k, us, mb in rr]))
    print()


def streams_tables(args, counts: list[int]) -> None:
    print(f"## Streams through one daemon (L={L}, order {ORDER}, {FPS:g} Hz each, {args.seconds:g} s, "
          f"max_hypotheses {args.max_hypotheses}, {args.rig_processes} rig processes, 1 subscriber, {args.transport})\n")
    tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"actseg-bench-{os.getpid()}"
    tmp.mkdir(parents=True, exist_ok=True)
    rows, runs = [], {}
    for k in counts:
        for run in range(args.repeats):
            r = streams_run(k, args.seconds, args.max_hypotheses, args.rig_processes, tmp, args.transport)
            r["ok"] = (r["processed"] == r["sent"] and r["dropped"] == 0 and r["gaps"] == 0
                       and r["updates"] == r["sent"] and r["p99_ms"] <= args.p99_target)
            runs.setdefault(k, []).append(r)
            lo, hi = r["p99_per_second_ms"]
            rows.append((k, *((run + 1,) if args.repeats > 1 else ()), r["sent"], r["processed"], r["dropped"],
                         r["gaps"], f"{r['p50_ms']:.2f}", f"{r['p99_ms']:.2f}", f"{lo:.1f}-{hi:.1f}",
                         f"{r['max_ms']:.2f}", f"{100 * r['daemon_cpu']:.0f}%", f"{100 * r['rig_cpu']:.0f}%",
                         f"{100 * r['sub_cpu']:.0f}%", f"{r['daemon_mean_publish_ms']:.3f}", f"{r['engine_us']:.0f}",
                         f"{r['batch']:.1f}", f"{r['rig_send_delay_ms']:.1f}", f"{r['daemon_cpu_us']:.1f}",
                         "yes" if r["ok"] else "NO"))
            print(f"  ... {k} streams, run {run + 1} of {args.repeats} done", file=sys.stderr, flush=True)
    print(table(["streams", *(["run"] if args.repeats > 1 else []), "frames sent", "processed", "dropped",
                 "seq gaps", "p50 ms", "p99 ms", "p99 of each second, ms", "max ms", "daemon CPU", "rigs CPU",
                 "subscriber CPU", "daemon recv->publish ms (mean)", "daemon engine us/frame",
                 "messages per batch", "rig max send delay ms", "daemon CPU us per frame", "sustained"], rows))
    print("\nDaemon pipeline stages, us per frames message received (actseg_stage_seconds_total over "
          "actseg_messages_in_total{type=\"frames\"}; wall time of the pipeline thread, per batch):\n")
    print(table(["streams", *(["run"] if args.repeats > 1 else []), *STAGES, "sum"],
                [(k, *((i + 1,) if args.repeats > 1 else ()), *(f"{r['stage_us'][st]:.2f}" for st in STAGES),
                  f"{sum(r['stage_us'].values()):.2f}")
                 for k, rs in runs.items() for i, r in enumerate(rs)]))
    # a count is sustained when it is in at least half of its runs, and never drops a frame
    best = max([k for k, rs in runs.items() if 2 * sum(r["ok"] for r in rs) >= len(rs)
                and all(r["dropped"] == 0 and r["processed"] == r["sent"] for r in rs)], default=0)
    if args.repeats > 1:
        print()
        print(table(["streams", "runs sustained", "p50 ms (median)", "p99 ms (median)", "p99 ms (min-max)"],
                    [(k, f"{sum(r['ok'] for r in rs)} of {len(rs)}",
                      f"{np.median([r['p50_ms'] for r in rs]):.2f}", f"{np.median([r['p99_ms'] for r in rs]):.2f}",
                      f"{min(r['p99_ms'] for r in rs):.2f}-{max(r['p99_ms'] for r in rs):.2f}")
                     for k, rs in runs.items()]))
    print(f"\nlatency = rig timestamp just before send -> subscriber receipt of the update (same host clock), "
          f"each stream's first {WARMUP_FRAMES} frames excluded; sustained = nothing dropped, no gaps, every update "
          f"received, p99 <= {args.p99_target:g} ms. Daemon engine us/frame = the daemon's "
          f"actseg_engine_seconds_total over its frames (engine threads slow each other down when both read "
          f"state from memory); messages per batch = actseg_ingest_batch_messages (sum over count).")
    print(f"\nMost streams sustained{' (in at least half of the runs)' if args.repeats > 1 else ''}: {best}   "
          f"(load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())})")


if __name__ == "__main__":
    sys.exit(main())
