"""Where shard i of n listens and keeps its state on one host: the layout `actseg serve --shards N` and the
systemd template `actseg@I.service` (`--shard-index I`) share, derived from the one configuration.

    shard i: ingest, publish, control = the configured ports + 10·i      (ShardSet.on_one_host's stride)
             metrics port             = metrics_port + i                   (0 stays off)
             state_dir, record_dir    = <configured>/shard-i
             [engine] workers = 0, [limits] max_engine_bytes = 0 (auto)  -> the host's share / n

The host's two automatic sizes are divided among the shards so that n shards together take what one daemon
would (n daemons that each took half the memory would promise the host n/2 of it); every explicit setting is
each shard's own, as for a single daemon. The endpoints must be tcp://HOST:PORT with explicit ports (an
ipc:// path or a `*` port has no "+ 10·i").
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from actseg.protocol.shards import ShardSet, ShardSetError
from actseg.service.daemon.admission import BUDGET_FRACTION, memory_limit
from actseg.service.daemon.config import MAX_SHARDS_ON_HOST, ConfigError, DaemonConfig
from actseg.service.daemon.engine_pool import available_cpus

STRIDE = 10                       # ports per shard (three used; room for a fourth socket later)
MIN_ENGINE_BYTES = 2**20          # [limits] max_engine_bytes' own lower bound


def _host_port(name: str, endpoint: str) -> tuple[str, int]:
    head, sep, port = endpoint.rpartition(":")
    if not head.startswith("tcp://") or not sep or not port.isdigit():
        raise ConfigError(f"{name}: {endpoint!r}: shards need tcp://HOST:PORT endpoints with explicit ports "
                          f"(shard i listens on PORT + {STRIDE}·i)")
    return head, int(port)


def _shifted(name: str, endpoint: str, index: int) -> str:
    head, port = _host_port(name, endpoint)
    shifted = port + STRIDE * index
    if shifted > 65535:
        raise ConfigError(f"{name}: shard {index} would listen on port {shifted} (> 65535): lower the base port "
                          f"or the shard count")
    return f"{head}:{shifted}"


def check_count(index: int | None, count: int) -> None:
    if not 1 <= count <= MAX_SHARDS_ON_HOST:
        raise ConfigError(f"shards.count (--shards): {count} is not in 1..{MAX_SHARDS_ON_HOST}")
    if index is not None and not 0 <= index < count:
        raise ConfigError(f"--shard-index {index}: not in 0..{count - 1} ([shards] count = {count} shards; set "
                          f"the count in the config or with --shards)")


def shard_config(config: DaemonConfig, index: int, count: int) -> DaemonConfig:
    """The configuration of shard `index` of `count` (module doc)."""
    check_count(index, count)
    endpoints = {name: _shifted(name, getattr(config, name), index) for name in ("ingest", "publish", "control")}
    metrics_port = config.metrics_port + index if config.metrics_port else 0
    if metrics_port > 65535:
        raise ConfigError(f"metrics_port: shard {index} would serve metrics on {metrics_port} (> 65535)")
    sub = f"shard-{index}"
    engine, limits = config.engine, config.limits
    if engine.workers == 0:
        engine = replace(engine, workers=max(1, available_cpus() // count))
    if limits.max_engine_bytes == 0:
        limit = memory_limit()
        if limit:
            limits = replace(limits, max_engine_bytes=max(MIN_ENGINE_BYTES, int(BUDGET_FRACTION * limit) // count))
    return replace(config, **endpoints, metrics_port=metrics_port, engine=engine, limits=limits,
                   state_dir=str(Path(config.state_dir) / sub) if config.state_dir else None,
                   record_dir=str(Path(config.record_dir) / sub) if config.record_dir else None)


def shard_set(config: DaemonConfig, count: int) -> ShardSet:
    """The shard set clients pass as --shards (its `to_text()`): every shard's three endpoints, in order."""
    check_count(None, count)
    rows = []
    for i in range(count):
        c = shard_config(config, i, count)
        rows.append(f"{c.ingest}|{c.publish}|{c.control}")
    try:
        return ShardSet.parse(",".join(rows))
    except ShardSetError as exc:           # e.g. publish on ingest + 10: shard 1's ingest
        raise ConfigError(f"the shards' endpoints overlap: {exc} (ingest, publish and control must lie within "
                          f"{STRIDE} ports of each other)") from None
