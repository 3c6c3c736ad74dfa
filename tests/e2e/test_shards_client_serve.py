"""The clients against `actseg serve --shards 3` itself: the shard set its "shards ready" line prints is what the
rig, the subscriber, the merged control and `actseg streams --shards` are given, and each stream is on its
hashed shard, seen by the subscriber whole."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import threading

from actseg.client.daemon_process import write_toml
from actseg.client.rig import RigPublisher
from actseg.client.sharded_control import ShardedControlClient
from actseg.client.subscriber import Subscriber
from actseg.protocol.shards import ShardSet, shard_for
from tests.e2e.test_shards_client import DIMS, DT, MODEL, collect_until_closed, names_on, seqs_without_gaps
from tests.helpers import CLI, free_shard_set, motion

COUNT = 3


def start_supervisor(tmp_path):
    """`actseg serve --shards 3` on free ports; returns (process, its "shards ready" record)."""
    base = int(free_shard_set(COUNT)[0].ingest.rsplit(":", 1)[1])
    cfg = tmp_path / "actseg.toml"
    write_toml({"heartbeat": {"interval": 0.1}, "shutdown": {"drain_timeout": 3.0}}, cfg)
    proc = subprocess.Popen([*CLI, "serve", "--config", str(cfg), "--shards", str(COUNT), "--state-dir",
                             str(tmp_path / "state"), "--ingest", f"tcp://127.0.0.1:{base}", "--publish",
                             f"tcp://127.0.0.1:{base + 1}", "--control", f"tcp://127.0.0.1:{base + 2}",
                             "--metrics-port", "0"], env=dict(os.environ, OMP_NUM_THREADS="1"),
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    ready, lines = threading.Event(), []
    found = {}

    def pump():
        for line in proc.stderr:
            lines.append(line)
            try:
                rec = json.loads(line)
            except ValueError:
                continue
            if rec.get("msg") == "shards ready":
                found.update(rec)
                ready.set()
        ready.set()

    threading.Thread(target=pump, daemon=True).start()
    if not ready.wait(180) or not found:
        proc.kill()
        proc.wait()
        raise AssertionError("no 'shards ready' line:\n" + "".join(lines[-20:]))
    return proc, found


def test_the_clients_use_the_shard_set_serve_prints(tmp_path):
    proc, ready = start_supervisor(tmp_path)
    try:
        text = ready["shards"]
        shards = ShardSet.parse(text)
        assert len(shards) == COUNT
        names = [names_on(COUNT, i, 1, "served")[0] for i in range(COUNT)]
        X = motion(160, DIMS, seed=21)
        with Subscriber(text, report_gaps=True) as sub, RigPublisher(text, timeout=20) as rig:
            assert sub.wait_ready(30), sub.not_ready_reason(30)
            for name in names:
                rig.open(name, DIMS, DT, **MODEL)
                rig.send_batch(name, X)
                rig.flush(name)
            listed = json.loads(subprocess.run([*CLI, "streams", "list", "--shards", text, "--json"],
                                               capture_output=True, text=True, timeout=60, check=True).stdout)
            assert listed["missing"] == {}
            assert sorted((r["stream"], r["shard"], r["frames"]) for r in listed["streams"]) == \
                sorted((n, shard_for(n, COUNT), 160) for n in names)
            with ShardedControlClient(text, timeout=10) as control:
                assert control.status().totals["streams"] == COUNT
            for name in names:
                assert rig.close_stream(name).frames == 160
            got = collect_until_closed(sub, names)
        assert sub.gaps == [] and all(seqs_without_gaps(m) for m in got.values())
        assert {n: sub.shard_of[n] for n in names} == {n: shard_for(n, COUNT) for n in names}
    finally:
        code = stop(proc)
    assert code == 0          # SIGTERM: every shard drained and stopped


def stop(proc, timeout: float = 60) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()
