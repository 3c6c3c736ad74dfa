"""Where shard i of n listens and keeps its state (shard_layout.py), and the supervisor's restart policy
(CrashWindow in shard_supervisor.py), without processes."""
from __future__ import annotations

from dataclasses import replace

import pytest

from actseg.protocol.shards import ShardSet
from actseg.service.daemon import shard_layout
from actseg.service.daemon.config import MAX_SHARDS_ON_HOST, ConfigError, load_config
from actseg.service.daemon.shard_layout import shard_config, shard_set
from actseg.service.daemon.shard_supervisor import BACKOFF_MAX, CrashWindow, describe_exit


def test_shard_i_is_the_configured_ports_plus_10_i_its_metrics_port_and_its_state_dir(monkeypatch):
    monkeypatch.setattr(shard_layout, "available_cpus", lambda: 8)
    monkeypatch.setattr(shard_layout, "memory_limit", lambda: 12 * 2**30)
    base = load_config(None, {"state_dir": "/var/lib/actseg", "record_dir": "/srv/rec", "shards.count": 3})
    c = shard_config(base, 2, 3)
    assert (c.ingest, c.publish, c.control) == ("tcp://127.0.0.1:5575", "tcp://127.0.0.1:5576", "tcp://127.0.0.1:5577")
    assert c.metrics_port == 9110
    assert (c.state_dir, c.record_dir) == ("/var/lib/actseg/shard-2", "/srv/rec/shard-2")
    # the automatic sizes are the host's, shared: 8 CPUs / 3 shards, half of 12 GiB / 3
    assert c.engine.workers == 2 and c.limits.max_engine_bytes == 2 * 2**30
    assert shard_set(base, 3) == ShardSet.on_one_host(3) and shard_set(base, 3).to_text() == (
        "tcp://127.0.0.1:5555,tcp://127.0.0.1:5565,tcp://127.0.0.1:5575")


def test_explicit_sizes_are_each_shards_own_and_metrics_off_stays_off():
    base = load_config(None, {"metrics_port": 0, "shards.count": 2})
    base = replace(base, engine=replace(base.engine, workers=3),
                   limits=replace(base.limits, max_engine_bytes=5 * 2**20))
    c = shard_config(base, 1, 2)
    assert c.metrics_port == 0 and c.engine.workers == 3 and c.limits.max_engine_bytes == 5 * 2**20
    assert c.state_dir is None and c.record_dir is None


@pytest.mark.parametrize("overrides, index, count, needle", [
    ({"ingest": "ipc:///run/actseg/in.sock"}, 0, 2, "tcp://HOST:PORT"),
    ({"ingest": "tcp://127.0.0.1:*"}, 0, 2, "explicit ports"),
    ({"ingest": "tcp://127.0.0.1:65530", "publish": "tcp://127.0.0.1:65531", "control": "tcp://127.0.0.1:65532"},
     1, 2, "65540"),
    ({}, 3, 3, "--shard-index 3: not in 0..2"),
    ({}, 0, MAX_SHARDS_ON_HOST + 1, f"not in 1..{MAX_SHARDS_ON_HOST}"),
])
def test_layouts_that_cannot_be_are_configuration_errors(overrides, index, count, needle):
    base = load_config(None, {"metrics_port": 0, **overrides})
    with pytest.raises(ConfigError, match=needle.replace("*", r"\*").replace(".", r"\.")):
        shard_config(base, index, count)


def test_endpoints_that_overlap_across_shards_are_refused():
    base = load_config(None, {"publish": "tcp://127.0.0.1:5565", "metrics_port": 0})   # shard 1's ingest
    with pytest.raises(ConfigError, match="overlap"):
        shard_set(base, 2)


def test_shards_table_is_validated():
    with pytest.raises(ConfigError, match="shards.count in 1..32"):
        load_config(None, {"shards.count": 0})
    cfg = load_config(None, {"shards.count": 4})
    assert (cfg.shards.count, cfg.shards.max_restarts, cfg.shards.restart_window) == (4, 5, 60.0)


def test_backoff_doubles_per_crash_in_the_window_and_the_crash_after_max_restarts_gives_up():
    w = CrashWindow(max_restarts=3, window=60.0)
    assert [w.crash(t) for t in (0.0, 1.0, 2.0)] == [0.5, 1.0, 2.0]
    assert w.crash(3.0) is None
    w = CrashWindow(max_restarts=3, window=60.0)
    assert [w.crash(t) for t in (0.0, 1.0, 2.0)] == [0.5, 1.0, 2.0]
    assert w.crash(61.5) == 1.0           # the crashes at 0 and 1 s have left the window: two within it
    w = CrashWindow(max_restarts=100, window=1e9)
    assert max(w.crash(float(t)) for t in range(20)) == BACKOFF_MAX


def test_exits_are_described_for_people():
    assert describe_exit(1) == "exit status 1" and describe_exit(-9) == "killed by SIGKILL"
