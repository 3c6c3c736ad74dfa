#!/usr/bin/env python3
"""Hostile-peer soak: honest streams through one daemon while other peers attack it (issue 16).

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_hostile_soak.py                 # 60 s quiet + 300 s hostile
    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_hostile_soak.py --seconds 20 --streams 4 --out /tmp/hs

One invocation, one daemon (loopback), two phases of --streams honest streams each (fixed settings, 120 Hz,
one frame per message, timestamps = send time, a reading subscriber):
1. *quiet*: the honest streams alone, for --quiet-seconds (the baseline);
2. *hostile*: the same again for --seconds while an attacker process (niced: on this machine it stands in for a
   peer on another host) sends malformed messages, floods opens and closes, loops list_streams / status /
   unknown snapshots on the control socket, holds half-open TCP connections to all three ports, keeps a
   subscriber that never reads, sends 2 MiB `frames` messages on the costliest stream settings (all_lags,
   lag 1024, dims 64) and messages over 4 MiB.
Checked: the daemon stays up; every honest stream's published messages are byte for byte those `replay
--local` computes (StreamSession.process on the same messages, encoded the same way); the honest p99 latency
(rig send -> subscriber) in phase 2 within 2x of phase 1; the daemon's peak RSS within the configured budget
(the quiet phase's peak + [limits] publish_buffer_bytes + the pipeline's carry bound + 32 MiB of slack). Prints a
table with the CPU model and writes <out>.md and <out>.json (default bench/results/hostile_soak_<date>).
Exit status 0 when every check holds.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import socket
import sys
import threading
import time
import zlib
from datetime import date
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu_model  # noqa: E402

DT = 1 / 120
DIMS = 12
SETTINGS = dict(order=3, noise_sd=0.05, coef_var=160.0, hazard=1 / 120, lag=30, max_hypotheses=64)
PUBLISH_BUFFER = 32 * 2**20


def motion(T: int, dims: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    X = np.zeros((T, dims))
    start = 0
    while start < T:
        n = int(rng.integers(80, 160))
        seg = slice(start, min(T, start + n))
        tt = (np.arange(seg.stop - seg.start)) * DT
        X[seg] = rng.normal(size=dims) * 0.5 + np.outer(tt, rng.normal(size=dims))
        start += n
    return X + rng.normal(scale=0.01, size=X.shape)


# ------------------------------------------------------------------------------------------ honest rigs
def run_honest(ingest: str, names: list[str], frames: int, out) -> None:
    """One process: every stream one frame per message at 120 Hz; reports the timestamps it sent."""
    from actseg.client.rig import RigPublisher

    data = {s: motion(frames, DIMS, seed=zlib.crc32(s.encode())) for s in names}
    rig = RigPublisher(ingest, timeout=60)
    for s in names:
        rig.open(s, DIMS, DT, **SETTINGS)
    out.put("opened")
    sent = {s: np.zeros(frames) for s in names}
    errors = []
    t0 = time.monotonic()
    for t in range(frames):
        delay = t0 + t * DT - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        for s in names:
            ts = time.time()
            sent[s][t] = ts
            try:
                rig.send(s, data[s][t], ts=ts)
            except Exception as exc:     # reported, not hidden
                errors.append(f"{s} {t}: {type(exc).__name__}: {exc}")
    for s in names:
        try:
            rig.close_stream(s, timeout=120)
        except Exception as exc:
            errors.append(f"{s} close: {type(exc).__name__}: {exc}")
    rig.close()
    out.put({"sent": {s: v.tolist() for s, v in sent.items()}, "errors": errors})


# ------------------------------------------------------------------------------------------ the attacker
def run_attacker(eps: dict, seconds: float, out) -> None:
    import msgpack
    import zmq

    from actseg.protocol import Close, Frames, Open, encode

    os.nice(10)
    stop = threading.Event()
    counts = {"malformed": 0, "opens": 0, "control": 0, "half_open": 0, "huge": 0, "oversize": 0}
    ctx = zmq.Context()

    def drain(sock):
        while sock.poll(0):
            sock.recv_multipart()

    def malformed_and_floods():
        s = ctx.socket(zmq.DEALER)
        s.setsockopt(zmq.LINGER, 0)
        s.connect(eps["ingest"])
        rng = np.random.default_rng(7)
        junk = [b"\x93garbage", b"\xc1", msgpack.packb({"v": 2, "type": "frames"}),
                msgpack.packb({"v": 1, "type": "nope"}), msgpack.packb({"v": 1, "type": "frames", "stream": "x"}),
                msgpack.packb([1, 2, 3]), b""]
        k = 0
        while not stop.is_set():
            for _ in range(10):
                s.send(junk[int(rng.integers(len(junk)))] if rng.random() < 0.7 else rng.bytes(64))
                counts["malformed"] += 1
            name = f"flood-{k % 40}"
            s.send(encode(Open(name, 3, DT, order=1, noise_sd=0.1, coef_var=10.0, hazard=0.05, lag=5,
                               max_hypotheses=8)))
            s.send(encode(Close(name)))
            counts["opens"] += 1
            k += 1
            drain(s)
            stop.wait(0.05)
        s.close()

    def control_loops():
        s = ctx.socket(zmq.DEALER)
        s.setsockopt(zmq.LINGER, 0)
        s.connect(eps["control"])
        reqs = [msgpack.packb({"v": 1, "type": "list_streams"}), msgpack.packb({"v": 1, "type": "status"}),
                msgpack.packb({"v": 1, "type": "snapshot", "stream": "no-such-stream"})]
        i = 0
        while not stop.is_set():
            s.send_multipart([b"", reqs[i % 3]])
            i += 1
            counts["control"] += 1
            s.poll(1000)
            drain(s)
        s.close()

    def half_open():
        ports = [int(eps[n].rsplit(":", 1)[1]) for n in ("ingest", "publish", "control")]
        held = []
        while not stop.is_set():
            while len(held) < 60:
                c = socket.create_connection(("127.0.0.1", ports[len(held) % 3]))
                c.sendall(b"\xff\x00\x00")      # the start of a ZMTP greeting, then nothing
                held.append(c)
                counts["half_open"] += 1
            stop.wait(1.0)
        for c in held:
            c.close()

    def huge():
        s = ctx.socket(zmq.DEALER)
        s.setsockopt(zmq.LINGER, 0)
        s.setsockopt(zmq.SNDHWM, 4)
        s.connect(eps["ingest"])
        s.send(encode(Open("huge", 64, DT, order=3, noise_sd=0.05, coef_var=160.0, hazard=0.01, lag=1024,
                           max_hypotheses=192, all_lags=True, decimation=1)))
        big = ctx.socket(zmq.DEALER)
        big.setsockopt(zmq.LINGER, 0)
        big.connect(eps["ingest"])
        rng = np.random.default_rng(3)
        counter, last_over = 0, 0.0
        while not stop.is_set():
            X = np.cumsum(rng.normal(scale=0.02, size=(4096, 64)), axis=0)
            try:
                s.send(encode(Frames("huge", counter, (counter + np.arange(4096)) * DT, X), validate=False),
                       zmq.NOBLOCK)
                counts["huge"] += 1
                counter += 4096
            except zmq.Again:
                pass
            if time.monotonic() - last_over > 10:
                big.send(b"\x00" * (5 * 2**20))       # over 4 MiB: libzmq disconnects this peer
                counts["oversize"] += 1
                last_over = time.monotonic()
            drain(s)
            stop.wait(5.0)
        s.close()
        big.close()

    stuck = ctx.socket(zmq.SUB)                     # subscribes to everything and never reads
    stuck.setsockopt(zmq.SUBSCRIBE, b"")
    stuck.setsockopt(zmq.RCVHWM, 1)
    stuck.setsockopt(zmq.RCVBUF, 4096)
    stuck.setsockopt(zmq.LINGER, 0)
    stuck.connect(eps["publish"])
    threads = [threading.Thread(target=f, daemon=True) for f in (malformed_and_floods, control_loops, half_open,
                                                                 huge)]
    for t in threads:
        t.start()
    out.put("attacking")
    stop.wait(seconds)
    stop.set()
    for t in threads:
        t.join(10)
    stuck.close()
    ctx.term()
    out.put(counts)


# ------------------------------------------------------------------------------------------ one phase
class RawCollector(threading.Thread):
    """Every published message of the honest streams, as bytes, with its arrival time."""

    def __init__(self, endpoint: str, prefix: bytes):
        super().__init__(daemon=True)
        import zmq
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.SUB)
        self.sock.setsockopt(zmq.RCVHWM, 0)
        self.sock.setsockopt(zmq.SUBSCRIBE, prefix)
        self.sock.setsockopt(zmq.SUBSCRIBE, b"$daemon")
        self.sock.connect(endpoint)
        self.got: dict[str, list] = {}
        self.heartbeat = threading.Event()
        self.stop = threading.Event()

    def run(self):
        while not self.stop.is_set():
            if not self.sock.poll(200):
                continue
            while self.sock.poll(0):
                topic, payload = self.sock.recv_multipart()
                if topic == b"$daemon":
                    self.heartbeat.set()
                    continue
                self.got.setdefault(topic.decode(), []).append((payload, time.time()))

    def close(self):
        self.stop.set()
        self.join(5)
        self.sock.close()
        self.ctx.term()


def expected(stream: str, frames: int, sent: list[float], incarnation: int) -> list[bytes]:
    """What `replay --local` publishes for these messages, encoded as the daemon encodes it (with the daemon's
    incarnation of the stream: each opening draws its own)."""
    from actseg.protocol import Frames, Open, Update, encode
    from actseg.protocol.codec import encode_update
    from actseg.service.daemon.config import Limits, ModelDefaults
    from actseg.service.stream.session import StreamSession
    from actseg.service.stream.settings import resolve_settings

    limits = Limits()
    session = StreamSession(stream, resolve_settings(Open(stream, DIMS, DT, **SETTINGS).settings(), ModelDefaults(),
                                                     limits), limits, incarnation=incarnation)
    X = motion(frames, DIMS, seed=zlib.crc32(stream.encode()))
    msgs = list(session.open_messages())
    for t in range(frames):
        msgs.extend(session.process(Frames(stream, t, np.array([sent[t]]), X[t:t + 1])).published)
    msgs.extend(session.close("close"))
    return [encode_update(m.stream, m.incarnation, m.seq, m.frame, m.lag, m.p, m.ts, m.step)
            if isinstance(m, Update) else encode(m, validate=False) for m in msgs]


def rss_kib(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def phase(daemon, eps, names, seconds, attack: bool) -> dict:
    import zmq

    from actseg.protocol import PUBLISH, Update, decode
    frames = int(round(seconds / DT))
    collector = RawCollector(eps["publish"], names[0].rsplit("-", 1)[0].encode())
    collector.start()
    if not collector.heartbeat.wait(10):
        raise SystemExit("bench_hostile_soak: no daemon heartbeat")
    spawn = mp.get_context("spawn")
    q_att = spawn.Queue()
    attacker = None
    if attack:
        attacker = spawn.Process(target=run_attacker, args=(eps, seconds + 5, q_att))
        attacker.start()
        assert q_att.get(timeout=60) == "attacking"
        time.sleep(2.0)
    q = spawn.Queue()
    rigs = spawn.Process(target=run_honest, args=(eps["ingest"], names, frames, q))
    rigs.start()
    assert q.get(timeout=120) == "opened"
    rss_peak, rss_samples, control_max = 0, [], 0.0
    ctx = zmq.Context()
    ctl = ctx.socket(zmq.DEALER)
    ctl.setsockopt(zmq.LINGER, 0)
    ctl.connect(eps["control"])
    import msgpack
    result = None
    while result is None:
        try:
            result = q.get(timeout=0.5)
        except Exception:
            pass
        rss = rss_kib(daemon.pid)
        rss_peak = max(rss_peak, rss)
        rss_samples.append(rss)
        t0 = time.monotonic()
        ctl.send_multipart([b"", msgpack.packb({"v": 1, "type": "status"})])
        if ctl.poll(30_000):
            ctl.recv_multipart()
        control_max = max(control_max, time.monotonic() - t0)
    rigs.join(30)
    counts = None
    if attacker is not None:
        counts = q_att.get(timeout=seconds + 120)
        attacker.join(30)
    time.sleep(1.0)
    collector.close()
    ctl.close()
    ctx.term()
    identical, lat = 0, []
    mismatches = []
    for s in names:
        got = [p for p, _ in collector.got.get(s, [])]
        incarnation = decode(got[0], PUBLISH).incarnation if got else 0
        want = expected(s, frames, result["sent"][s], incarnation)
        if got == want:
            identical += 1
        else:
            mismatches.append(f"{s}: {len(got)} messages, {len(want)} expected")
        for payload, t_arr in collector.got.get(s, []):
            m = decode(payload, PUBLISH)
            if isinstance(m, Update):
                lat.extend((t_arr - m.ts[~np.isnan(m.ts)]).tolist())
    lat_ms = np.array(lat) * 1e3
    return {"frames_per_stream": frames, "streams": len(names), "identical_streams": identical,
            "mismatches": mismatches[:5], "rig_errors": len(result["errors"]), "rig_error_examples":
            result["errors"][:3], "latency_ms": {k: round(float(np.percentile(lat_ms, p)), 2) for k, p in
                                                 (("p50", 50), ("p99", 99), ("max", 100))} if lat_ms.size else {},
            "rss_peak_mib": round(rss_peak / 1024, 1), "control_status_max_s": round(control_max, 3),
            "attacks": counts}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=300.0, help="the hostile phase (default 300)")
    p.add_argument("--quiet-seconds", type=float, default=None, help="the quiet baseline (default: seconds / 5, "
                   "at least 10)")
    p.add_argument("--streams", type=int, default=20)
    p.add_argument("--out", default=None, help="results path without suffix (default bench/results/"
                   "hostile_soak_<date>)")
    args = p.parse_args(argv)
    quiet_s = args.quiet_seconds if args.quiet_seconds is not None else max(10.0, args.seconds / 5)
    out = Path(args.out) if args.out else Path(__file__).parent / "results" / f"hostile_soak_{date.today()}"

    from actseg.client.daemon_process import DaemonProcess
    from actseg.service.daemon.pipeline import CARRY_BYTES

    cfg = {"limits": {"publish_buffer_bytes": PUBLISH_BUFFER, "stream_idle_timeout": 30.0},
           "heartbeat": {"interval": 0.2}}
    started = time.time()
    with DaemonProcess(cfg) as d:
        eps = {"ingest": d.ingest, "publish": d.publish, "control": d.control}
        rss_start = rss_kib(d.pid)
        quiet = phase(d, eps, [f"quiet-{i:02d}" for i in range(args.streams)], quiet_s, attack=False)
        hostile = phase(d, eps, [f"honest-{i:02d}" for i in range(args.streams)], args.seconds, attack=True)
        alive = d.proc.poll() is None
        d.stop()
    budget_mib = quiet["rss_peak_mib"] + (PUBLISH_BUFFER + CARRY_BYTES) / 2**20 + 32
    q99, h99 = quiet["latency_ms"].get("p99", float("nan")), hostile["latency_ms"].get("p99", float("nan"))
    checks = {
        "daemon_up": alive,
        "honest_identical": (quiet["identical_streams"] == args.streams and
                             hostile["identical_streams"] == args.streams),
        "p99_within_2x_quiet": bool(h99 <= 2 * q99),
        "rss_within_budget": hostile["rss_peak_mib"] <= budget_mib,
    }
    report = {"cpu": cpu_model(), "cores": os.cpu_count(), "date": str(date.today()),
              "load_average_end": round(os.getloadavg()[0], 2), "seconds": args.seconds, "quiet_seconds": quiet_s,
              "streams": args.streams, "rate_hz": 1 / DT, "dims": DIMS, "settings": SETTINGS,
              "publish_buffer_bytes": PUBLISH_BUFFER, "carry_bytes": CARRY_BYTES,
              "rss_start_mib": round(rss_start / 1024, 1), "rss_budget_mib": round(budget_mib, 1),
              "quiet": quiet, "hostile": hostile, "checks": checks, "wall_s": round(time.time() - started, 1)}
    rows = [("honest streams byte-identical to replay --local", f"{quiet['identical_streams']}/{args.streams}",
             f"{hostile['identical_streams']}/{args.streams}"),
            ("latency p50 / p99 / max, ms", "{p50} / {p99} / {max}".format(**quiet["latency_ms"]),
             "{p50} / {p99} / {max}".format(**hostile["latency_ms"])),
            ("daemon peak RSS, MiB", quiet["rss_peak_mib"], f"{hostile['rss_peak_mib']} (budget {budget_mib:.0f})"),
            ("slowest control status round trip, s", quiet["control_status_max_s"],
             hostile["control_status_max_s"]),
            ("rig errors", quiet["rig_errors"], hostile["rig_errors"])]
    lines = [f"# Hostile-peer soak, {report['date']}", "",
             f"CPU: {report['cpu']}, {report['cores']} cores; load average at the end {report['load_average_end']}",
             f"{args.streams} honest streams x 120 Hz (one frame per message, dims {DIMS}, fixed settings); quiet "
             f"{quiet_s:g} s, then hostile {args.seconds:g} s; command: `bench/bench_hostile_soak.py "
             f"--seconds {args.seconds:g} --streams {args.streams}`", "",
             "| | quiet | hostile |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    lines += ["", f"Attacks sent: {hostile['attacks']}", "",
              "Checks: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in checks.items())]
    text = "\n".join(lines) + "\n"
    print(text)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text(text)
    out.with_suffix(".json").write_text(json.dumps(report, indent=2) + "\n")
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
