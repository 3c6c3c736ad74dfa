#!/usr/bin/env python3
"""How many live streams one host carries: real daemons on loopback, driven by the lean load of bench/loadgen.py.

    .venv/bin/python bench/bench_streams.py --streams 50                      # one point
    .venv/bin/python bench/bench_streams.py --sweep --repeats 2 --out bench/results/streams_DATE
    .venv/bin/python bench/bench_streams.py --sweep --shards 2                # 2 daemons, streams placed by id
    .venv/bin/python bench/bench_streams.py --null-sink --sweep               # the load's own ceiling
    .venv/bin/python bench/bench_streams.py --quick                           # 4 s at 10 and 25 streams

Each point starts fresh processes: the daemon(s) (`actseg serve` via client/daemon_process.py, loopback, the
daemon's defaults but max_streams raised to the stream count when it is above 256, warnings-only logs), one
subscriber and one generator process (bench/loadgen.py). Every stream is 30 joint angles of real motion capture
at 120 Hz, one frame per message, opened with dims, dt and channel names only (the daemon's default settings:
analysis at 30 Hz, self-calibration) unless --settings names more. With --shards N the daemons take the layout of
`actseg serve --shards N` (ShardSet.on_one_host: ports base + 10·i, each its own metrics port, each
[engine] workers = CPUs // N; with --state-dir each its own state directory), the generator sends each stream to its shard by ShardSet.shard_for and the
subscriber listens to every shard.

Columns. msg/s: frames sent over the sending window (offered: streams × 120). Latency: per analysis step, the
subscriber's receipt of the update row for step j minus the generator's send of the frame that completes step j
(CLOCK_MONOTONIC, one clock on the host); each stream's first 60 frames are left out. drops: frames sent and not
acknowledged (by an ack, or by the `closed` that answers the stream's close), plus frames refused. gaps: seq numbers the subscriber never saw. CPU: each process's user +
system time over the sending window (/proc), as % of one core; "workers": the daemons' child processes
(calibration fits); CPU us/msg: CPU seconds per frame message sent. RSS: resident memory at the end of the
sending window. late p99: how late the generator sent, against its schedule. A point is sustained when
p99 <= --p99-target (5 ms), nothing dropped or refused, no gap, every update row arrived, and msg/s within 2 % of
offered. Per-stage daemon time comes from the daemons' Prometheus metrics actseg_stage_seconds_total{stage} and
actseg_stage_messages_total{stage} (n/a where a daemon does not export them).

Not run by the test suite (tests/bench/test_bench_streams.py runs a short point). The numbers depend on what else
runs on the machine: the load average is printed with them.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]
from loadgen import FPS, step_latencies_ms, stream_names  # noqa: E402  bench/loadgen.py
from machine import cpu_model  # noqa: E402  bench/machine.py
from process_cpu import descendants, rss_bytes, tree_cpu_seconds  # noqa: E402  bench/process_cpu.py
from tables import table  # noqa: E402  bench/tables.py

from actseg.client.daemon_process import DaemonProcess  # noqa: E402
from actseg.service.daemon.engine_pool import available_cpus  # noqa: E402
from tests.helpers import free_shard_set  # noqa: E402  the shard layout on ports free now, as the tests pick them

LOADGEN = HERE / "loadgen.py"
SWEEP = (25, 50, 100, 150, 200, 300)
QUICK_SWEEP = (10, 25)
WARMUP_FRAMES = 60
RATE_TOLERANCE = 0.02
_STAGE = re.compile(r'^actseg_stage_(seconds|messages)_total\{stage="([^"]+)"\}\s+(\S+)$')


def stage_metrics(texts: list[str]) -> dict[str, dict[str, float]]:
    """{stage: {seconds, messages}} summed over the daemons' /metrics texts; {} when none exports them."""
    stages: dict[str, dict[str, float]] = {}
    for text in texts:
        for line in text.splitlines():
            m = _STAGE.match(line)
            if m:
                kind, stage, value = m.groups()
                stages.setdefault(stage, {"seconds": 0.0, "messages": 0.0})[kind] += float(value)
    return stages


def metric_sum(texts: list[str], name: str) -> float:
    total = 0.0
    for text in texts:
        for line in text.splitlines():
            if line.startswith(name + " ") or line.startswith(name + "{"):
                total += float(line.split()[-1])
    return total


class Sinks:
    """The processes the generator sends to: N daemons, or N null sinks. `pids`, `shards`, `metrics()`."""

    def __init__(self, count: int, streams: int, null_sink: bool, state_dir: Path | None,
                 daemon_config: dict | None = None):
        self.count, self.null_sink = count, null_sink
        self.shards = free_shard_set(count)
        self.daemons: list[DaemonProcess] = []
        self.procs: list[subprocess.Popen] = []
        config = {"log": {"level": "warning"}}
        if streams > 256:
            config["limits"] = {"max_streams": streams}
        if count > 1:    # each shard's share of the CPUs, as `actseg serve --shards N` gives it (shard_layout.py)
            config["engine"] = {"workers": max(1, available_cpus() // count)}
        for table, values in (daemon_config or {}).items():   # --daemon-config: merged table by table
            config.setdefault(table, {}).update(values)
        for i, shard in enumerate(self.shards):
            if null_sink:
                p = subprocess.Popen([sys.executable, str(LOADGEN), "null-sink", "--ingest", shard.ingest,
                                      "--publish", shard.publish], stdout=subprocess.PIPE, text=True)
                assert json.loads(p.stdout.readline())["ready"]
                self.procs.append(p)
                continue
            args = ["--ingest", shard.ingest, "--publish", shard.publish, "--control", shard.control]
            if state_dir is not None:
                (state_dir / f"shard{i}").mkdir(parents=True, exist_ok=True)
                args += ["--state-dir", str(state_dir / f"shard{i}")]
            self.daemons.append(DaemonProcess(config, args=args).start())

    @property
    def pids(self) -> list[int]:
        return [d.pid for d in self.daemons] + [p.pid for p in self.procs]

    def metrics(self) -> list[str]:
        return [d.metrics_text() for d in self.daemons]

    def stop(self) -> None:
        for d in self.daemons:
            d.stop()
        for p in self.procs:
            p.terminate()
            p.wait(10)


def start_role(role: str, *args: str, stdin: bool = False) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(LOADGEN), role, *args], stdout=subprocess.PIPE, text=True,
                            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                            env=dict(os.environ, OMP_NUM_THREADS="1"))


def read_json_line(proc: subprocess.Popen, what: str) -> dict:
    line = proc.stdout.readline()
    if not line:
        raise RuntimeError(f"{what} ended without a report (exit {proc.wait()})")
    return json.loads(line)


def run_point(streams: int, seconds: float, shards: int = 1, null_sink: bool = False, settings: str = "",
              state: bool = False, p99_target: float = 5.0, tick_ms: float | None = None,
              daemon_config: dict | None = None) -> dict:
    """One run: fresh sinks, subscriber and generator; returns the row's numbers."""
    with tempfile.TemporaryDirectory(prefix="actseg-streams-") as tmp:
        tmp = Path(tmp)
        sinks = Sinks(shards, streams, null_sink, tmp / "state" if state else None, daemon_config)
        try:
            sub = start_role("subscriber", "--publish", ",".join(s.publish for s in sinks.shards),
                             "--streams", str(streams), "--daemons", str(shards), "--out", str(tmp / "sub"))
            if not read_json_line(sub, "subscriber")["ready"]:
                raise RuntimeError("the subscriber heard no heartbeat from every daemon")
            gen = start_role("generator", "--shards", sinks.shards.to_text(), "--streams", str(streams),
                             "--seconds", str(seconds), "--settings", settings, "--out", str(tmp / "gen"),
                             *(["--tick-ms", str(tick_ms)] if tick_ms is not None else []), stdin=True)
            opened = read_json_line(gen, "generator")["opened"]
            pids = {"generator": [gen.pid], "subscriber": [sub.pid], "daemon": sinks.pids}
            before = {k: [tree_cpu_seconds(p) for p in v] for k, v in pids.items()}
            t0 = time.monotonic()
            gen.stdin.write("go\n")
            gen.stdin.flush()
            sent_line = read_json_line(gen, "generator")
            wall = time.monotonic() - t0
            after = {k: [tree_cpu_seconds(p) for p in v] for k, v in pids.items()}
            rss = [rss_bytes(p) for p in sinks.pids]
            workers_rss = [sum(rss_bytes(c) for c in descendants(p)) for p in sinks.pids]
            read_json_line(gen, "generator")            # done: acknowledged and closed
            gen.wait(60)
            sub.wait(120)
            texts = sinks.metrics()
        finally:
            sinks.stop()
        g = json.loads((tmp / "gen.json").read_text())
        s = json.loads((tmp / "sub.json").read_text())
        lat = step_latencies_ms(np.load(tmp / "gen.npy"), np.load(tmp / "sub.npz"), WARMUP_FRAMES)

    def cpu(role: str, part: int) -> float:
        return sum(a[part] - b[part] for a, b in zip(after[role], before[role])) / wall

    offered = streams * FPS
    msg_s = g["sent"] / sent_line["send_wall_s"]
    expected_rows = streams * (g["frames_per_stream"] // g["decimation"])
    drops = g["sent"] - g["acked"] + g["refused"]
    placed = [sinks.shards.shard_for(name) for name in stream_names(streams)]
    row = {"streams": streams, "shards": shards, "null_sink": null_sink, "seconds": seconds, "opened": opened,
           "streams_per_shard": [placed.count(i) for i in range(shards)],
           "daemon_rss_mb": [b / 2 ** 20 for b in rss], "workers_rss_mb": [b / 2 ** 20 for b in workers_rss],
           "offered_msg_s": offered, "msg_s": msg_s, "sent": g["sent"], "acked": g["acked"],
           "refused": g["refused"], "errors": g["errors"], "drops": drops, "gaps": s["gaps"],
           "update_rows": s["update_rows"], "expected_rows": expected_rows, "latency_samples": int(lat.size),
           "p50_ms": float(np.percentile(lat, 50)) if lat.size else float("nan"),
           "p99_ms": float(np.percentile(lat, 99)) if lat.size else float("nan"),
           "max_ms": float(lat.max()) if lat.size else float("nan"),
           "cpu": {"generator": cpu("generator", 0), "subscriber": cpu("subscriber", 0),
                   "daemon": cpu("daemon", 0), "daemon_workers": cpu("daemon", 1)},
           # CPU per frame message sent, which a loaded machine distorts less than CPU %
           "cpu_us_per_msg": {"generator": cpu("generator", 0) * wall / max(1, g["sent"]) * 1e6,
                              "subscriber": cpu("subscriber", 0) * wall / max(1, g["sent"]) * 1e6,
                              "daemon": cpu("daemon", 0) * wall / max(1, g["sent"]) * 1e6},
           "generator_late_ms": g["lateness_ms"], "blocked_sends": g["blocked_sends"],
           "held_by_window": g["held_by_window"], "all_acked": g["all_acked"], "all_closed": g["all_closed"],
           "stages": stage_metrics(texts), "frames_in": metric_sum(texts, "actseg_frames_in_total")}
    row["sustained"] = bool(row["p99_ms"] <= p99_target and drops == 0 and row["gaps"] == 0
                            and row["update_rows"] >= expected_rows and opened == streams
                            and abs(msg_s - offered) <= RATE_TOLERANCE * offered)
    return row


# ------------------------------------------------------------------------------------------------ tables
def pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def shards_cell(r: dict) -> str:
    """"1", "3 (34/33/33)": the shard count and, for several, how many streams each got; "null": null sinks."""
    text = str(r["shards"]) if r["shards"] == 1 else f"{r['shards']} ({'/'.join(map(str, r['streams_per_shard']))})"
    return text + (" null" if r["null_sink"] else "")


def points_table(rows: list[dict]) -> str:
    return table(["streams", "shards", "msg/s (offered)", "p50 ms", "p99 ms", "max ms", "drops", "seq gaps",
                  "update rows (expected)", "generator CPU", "subscriber CPU", "daemon CPU", "workers CPU",
                  "CPU us/msg gen, sub, daemon", "daemon RSS MB (+ workers)", "generator late p99 ms",
                  "sustained"],
                 [(r["streams"], shards_cell(r),
                   f"{r['msg_s']:.0f} ({r['offered_msg_s']:.0f})", f"{r['p50_ms']:.2f}", f"{r['p99_ms']:.2f}",
                   f"{r['max_ms']:.1f}", r["drops"], r["gaps"], f"{r['update_rows']} ({r['expected_rows']})",
                   pct(r["cpu"]["generator"]), pct(r["cpu"]["subscriber"]), pct(r["cpu"]["daemon"]),
                   pct(r["cpu"]["daemon_workers"]),
                   ", ".join(f"{r['cpu_us_per_msg'][k]:.1f}" for k in ("generator", "subscriber", "daemon")),
                   f"{sum(r['daemon_rss_mb']):.0f} (+ {sum(r['workers_rss_mb']):.0f})",
                   f"{r['generator_late_ms']['p99']:.2f}",
                   "yes" if r["sustained"] else "NO") for r in rows])


STAGE_ORDER = ("recv", "decode", "admit", "engine", "events", "encode", "publish", "ack")


def stages_table(rows: list[dict]) -> str:
    seen = {stage for r in rows for stage in r["stages"]}
    names = [n for n in STAGE_ORDER if n in seen] + sorted(seen - set(STAGE_ORDER))
    if not names:
        return "Per-stage daemon time: n/a (the daemon exports no actseg_stage_seconds_total)."
    headers = ["streams", *[f"{n} us/msg" for n in names]]
    body = []
    for r in rows:
        cells = []
        for n in names:
            st = r["stages"].get(n)
            cells.append(f"{st['seconds'] / st['messages'] * 1e6:.1f}" if st and st["messages"] else "n/a")
        body.append((r["streams"], *cells))
    return table(headers, body)


def report(rows: list[dict], args, title: str) -> str:
    lines = [f"## {title}", "",
             f"CPU: {cpu_model()} ({os.cpu_count()} cores); {args.seconds:g} s per run; load average before: "
             f"{args.load_before}, after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}", "",
             points_table(rows), ""]
    if not rows[0]["null_sink"]:
        lines += [stages_table(rows), ""]
    best = max([r["streams"] for r in rows if r["sustained"]], default=0)
    counts = sorted({r["streams"] for r in rows})
    verdict = {k: sum(r["sustained"] for r in rows if r["streams"] == k) for k in counts}
    runs = {k: sum(1 for r in rows if r["streams"] == k) for k in counts}
    lines.append("Sustained: " + ", ".join(f"{k}: {verdict[k]} of {runs[k]}" for k in counts)
                 + f"; most streams sustained in some run: {best}")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--streams", default=None, help="stream counts, comma-separated (default 50; --sweep: "
                    + ",".join(map(str, SWEEP)) + ")")
    ap.add_argument("--sweep", action="store_true", help="every stream count of the sweep")
    ap.add_argument("--seconds", type=float, default=20.0, help="seconds of frames per run (default 20)")
    ap.add_argument("--repeats", type=int, default=1, help="runs per stream count (default 1)")
    ap.add_argument("--quick", action="store_true", help="4 s runs at 10 and 25 streams")
    ap.add_argument("--shards", type=int, default=1, help="daemons in the on-one-host shard layout (default 1)")
    ap.add_argument("--null-sink", action="store_true",
                    help="send to stand-in daemons that only count, ack and publish (the load's own ceiling)")
    ap.add_argument("--state-dir", action="store_true", help="give every daemon its own state directory")
    ap.add_argument("--settings", default="", help='JSON settings every open names, e.g. \'{"order": 3}\'')
    ap.add_argument("--daemon-config", default="",
                    help='JSON daemon config tables merged into the daemons\' TOML, e.g. \'{"engine": {"workers": 1}}\'')
    ap.add_argument("--p99-target", type=float, default=5.0, help="ms (default 5)")
    ap.add_argument("--tick-ms", type=float, default=None, help="the generator's shortest sleep (default 0.5)")
    ap.add_argument("--out", default=None, help="also write OUT.md and OUT.json")
    ap.add_argument("--title", default=None)
    args = ap.parse_args()
    if args.quick:
        args.seconds = min(args.seconds, 4.0)
    if args.streams:
        counts = [int(c) for c in args.streams.split(",")]
    else:
        counts = list(QUICK_SWEEP if args.quick else SWEEP if args.sweep else (50,))
    args.load_before = " ".join(f"{x:.2f}" for x in os.getloadavg())
    rows = []
    for k in counts:
        for run in range(args.repeats):
            r = run_point(k, args.seconds, args.shards, args.null_sink, args.settings, args.state_dir,
                          args.p99_target, args.tick_ms, json.loads(args.daemon_config or "{}"))
            r["tick_ms"] = args.tick_ms
            r["run"] = run + 1
            rows.append(r)
            print(f"  ... {k} streams, run {run + 1}: p99 {r['p99_ms']:.2f} ms, drops {r['drops']}, "
                  f"gaps {r['gaps']}, {'sustained' if r['sustained'] else 'NOT sustained'}",
                  file=sys.stderr, flush=True)
    title = args.title or (f"Streams through {args.shards} {'null sink' if args.null_sink else 'daemon'}"
                           f"{'s' if args.shards > 1 else ''}")
    text = report(rows, args, title)
    print(text)
    if args.out:
        Path(args.out + ".md").write_text(text + "\n")
        Path(args.out + ".json").write_text(json.dumps({"cpu_model": cpu_model(), "args": {
            k: v for k, v in vars(args).items()}, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
