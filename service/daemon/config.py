"""Daemon configuration: built-in defaults < TOML file (`--config`) < command-line flags.

The file's layout is documented key by key in deploy/config/actseg.toml. Top-level keys are the long flags of
`actseg serve` with "-" as "_"; tables group the rest. Unknown keys and wrong types are errors at start-up (a
typo must not silently fall back to a default). [limits] may only tighten the protocol's own limits.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from actseg.protocol import limits as wire
from actseg.service.stream.defaults import ModelDefaults, StreamLimits
from actseg.service.stream.event_policy import DEFAULT_POLICY, DEFAULT_THRESHOLD


class ConfigError(ValueError):
    """The configuration file or a flag is invalid; the message names the key."""


@dataclass(frozen=True)
class Limits(StreamLimits):
    """[limits]: the per-stream limits (StreamLimits: max_dims, max_lag, max_hypotheses, max_stream_bytes,
    max_gap_frames) and the daemon's own."""
    max_streams: int = 256
    max_batch_frames: int = wire.MAX_BATCH_FRAMES
    max_message_bytes: int = wire.MAX_MESSAGE_BYTES
    publish_hwm: int = 10_000        # PUB send high-water mark per subscriber: a slow subscriber loses messages
    publish_buffer_bytes: int = 64 * 2**20   # ... and the bytes queued for one subscriber: the high-water mark is
                                     # at most this / the largest message a stream publishes (64 KiB)
    stream_idle_timeout: float = 60.0  # seconds without frames or heartbeats before a stream is closed (0: never)
    ingest_hwm: int = 10_000         # ROUTER receive high-water mark (beyond it TCP pushes back on the rig)
    ack_interval: float = 0.05       # seconds between acks of one stream (a heartbeat asks for one at once)
    max_engine_bytes: int = 0        # engine memory all streams together may hold; 0: half of the memory this
                                     # process may use (cgroup limit or physical memory; admission.py)
    peer_share: float = 0.5          # fraction of max_streams and of max_engine_bytes one peer may hold (1: no cap)
    quota_local_peers: bool = False  # peer_share also for loopback and ipc:// peers without Curve (one host: they
                                     # all are one peer, so by default the host's clients share the whole daemon)
    control_rate: float = 200.0      # control requests per second one peer may make (bursts of as many); 0: any
    max_connections: int = 0         # connections held at once over the three sockets; beyond, new ones are
                                     # closed at once; 0: half of the file descriptors left after start-up
    handshake_timeout: float = 10.0  # seconds a connection may take to finish the ZMTP/Curve handshake


@dataclass(frozen=True)
class Checkpoint:
    every_frames: int = 600
    every_seconds: float = 5.0


@dataclass(frozen=True)
class Recording:
    """--record-dir's quota and rotation (recorder.py); 0 turns a bound off."""
    max_total_bytes: int = 10 * 2**30    # the oldest finished recordings are deleted beyond this
    max_files: int = 1000                # ... or beyond this many finished recordings
    max_file_bytes: int = 2**30          # a longer recording continues in a new file


@dataclass(frozen=True)
class Shutdown:
    drain_timeout: float = 10.0


@dataclass(frozen=True)
class Log:
    level: str = "info"


@dataclass(frozen=True)
class Events:
    policy: str = DEFAULT_POLICY     # "detector" (actseg.service.online.boundary_detector) or "threshold" (q_t(D) alone)
    threshold: float = DEFAULT_THRESHOLD          # detector: open/confirm at this window mass; threshold: q_t(D) at least this
    keep_recent: int = 256           # boundary events kept per stream for snapshots


@dataclass(frozen=True)
class Engine:
    workers: int = 0                 # engine threads; 0: one per CPU this process may use (its affinity mask)


@dataclass(frozen=True)
class Calibration:
    """Self-calibrating streams' fits run in worker processes at low CPU priority, off the event loop."""
    workers: int = 1                 # worker processes (fits queue when all are busy)
    timeout_s: float = 60.0          # a fit not back by then counts as failed (the stream keeps its settings)
    max_hold_s: float = 2.0          # a stream at its switch frame holds its frames at most this long for a late
                                     # fit; then it goes on and switches when the fit is in (0: never hold)


@dataclass(frozen=True)
class Heartbeat:
    interval: float = 1.0            # seconds between daemon_heartbeat messages on topic "$daemon"


@dataclass(frozen=True)
class Curve:
    """CurveZMQ on all three sockets (service/daemon/auth.py). Both empty: plain sockets (the default)."""
    server_secret_key: str | None = None     # the daemon's NAME.key_secret (`actseg keys create`)
    allowed_clients_dir: str | None = None   # directory of the allowed clients' public NAME.key files


#: The most shards `actseg serve --shards N` runs on one host. Each shard is a whole daemon process (its own
#: interpreter, numba code, engine threads and calibration worker; docs/decisions/shards-on-one-host.md gives its
#: idle size), so past the host's core count more shards add memory and context switches, not throughput; 32 also
#: keeps the port span (10 per shard) and the metrics ports (one per shard) small. More shards belong on more
#: hosts (shard sets name any endpoints: protocol/SPEC.md, "Shards").
MAX_SHARDS_ON_HOST = 32


@dataclass(frozen=True)
class Shards:
    """[shards]: `actseg serve` as a supervisor of `count` daemons on one host (shard_supervisor.py)."""
    count: int = 1                   # 1: one daemon, no supervisor
    max_restarts: int = 5            # restarts of one shard within restart_window; its next crash in the window
    restart_window: float = 60.0     # ends the supervisor (exit 1): a shard that keeps failing needs a person


@dataclass(frozen=True)
class DaemonConfig:
    ingest: str = "tcp://127.0.0.1:5555"
    publish: str = "tcp://127.0.0.1:5556"
    control: str = "tcp://127.0.0.1:5557"
    metrics_bind: str = "127.0.0.1"
    metrics_port: int = 9108         # 0: no metrics endpoint
    state_dir: str | None = None
    record_dir: str | None = None
    checkpoint: Checkpoint = field(default_factory=Checkpoint)
    recording: Recording = field(default_factory=Recording)
    model: ModelDefaults = field(default_factory=ModelDefaults)
    limits: Limits = field(default_factory=Limits)
    shutdown: Shutdown = field(default_factory=Shutdown)
    log: Log = field(default_factory=Log)
    events: Events = field(default_factory=Events)
    engine: Engine = field(default_factory=Engine)
    heartbeat: Heartbeat = field(default_factory=Heartbeat)
    calibration: Calibration = field(default_factory=Calibration)
    curve: Curve = field(default_factory=Curve)
    shards: Shards = field(default_factory=Shards)


_TABLES = {"checkpoint": Checkpoint, "recording": Recording, "model": ModelDefaults, "limits": Limits, "shutdown": Shutdown, "log": Log,
           "events": Events, "engine": Engine, "heartbeat": Heartbeat, "calibration": Calibration,
           "curve": Curve, "shards": Shards}
_CLI_KEYS = ("ingest", "publish", "control", "state_dir", "metrics_port", "record_dir", "metrics_bind",
             "curve.server_secret_key", "curve.allowed_clients_dir", "shards.count")   # "table.key": a key of that table


def _coerce(owner: str, name: str, value: Any, annotation: str):
    """Check one value against its field's annotation (as written in the dataclass, a string)."""
    key = f"{owner}{name}"
    optional = "None" in annotation
    if value is None:
        if optional:
            return None
        raise ConfigError(f"{key}: a value is required")
    if annotation.startswith("bool"):
        if type(value) is not bool:
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if annotation.startswith("int"):
        if type(value) is not int:
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if annotation.startswith("float"):
        if type(value) not in (int, float) or not math.isfinite(value):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if annotation.startswith("str"):
        if type(value) is not str:
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{key}: unsupported setting")  # pragma: no cover


def _build(cls, table: dict, owner: str):
    known = {f.name: f for f in fields(cls)}
    values = {}
    for name, value in table.items():
        if name not in known:
            raise ConfigError(f"{owner}{name}: unknown setting (known: {', '.join(sorted(known))})")
        values[name] = _coerce(owner, name, value, str(known[name].type))
    return cls(**values)


def _validate(cfg: DaemonConfig) -> DaemonConfig:
    lim, m = cfg.limits, cfg.model
    checks = [
        (1 <= lim.max_streams <= wire.MAX_STREAMS_IN_LIST, f"limits.max_streams in 1..{wire.MAX_STREAMS_IN_LIST}"),
        (1 <= lim.max_dims <= wire.MAX_DIMS, f"limits.max_dims in 1..{wire.MAX_DIMS}"),
        (1 <= lim.max_batch_frames <= wire.MAX_BATCH_FRAMES, f"limits.max_batch_frames in 1..{wire.MAX_BATCH_FRAMES}"),
        (1024 <= lim.max_message_bytes <= wire.MAX_MESSAGE_BYTES,
         f"limits.max_message_bytes in 1024..{wire.MAX_MESSAGE_BYTES}"),
        (0 <= lim.max_lag <= wire.MAX_LAG, f"limits.max_lag in 0..{wire.MAX_LAG}"),
        (1 <= lim.max_hypotheses <= wire.MAX_HYPOTHESES, f"limits.max_hypotheses in 1..{wire.MAX_HYPOTHESES}"),
        (lim.publish_hwm >= 0 and lim.ingest_hwm >= 0, "limits.publish_hwm and ingest_hwm >= 0"),
        (lim.publish_buffer_bytes >= 2**20, "limits.publish_buffer_bytes >= 1 MiB"),
        (lim.stream_idle_timeout >= 0, "limits.stream_idle_timeout >= 0"),
        (0 <= lim.ack_interval <= 10, "limits.ack_interval in 0..10 s"),
        (lim.max_stream_bytes >= 2**20, "limits.max_stream_bytes >= 1 MiB"),
        (lim.max_engine_bytes == 0 or lim.max_engine_bytes >= 2**20, "limits.max_engine_bytes 0 (auto) or >= 1 MiB"),
        (0 < lim.peer_share <= 1, "limits.peer_share in (0, 1]"),
        (lim.control_rate >= 0, "limits.control_rate >= 0"),
        (lim.max_connections >= 0, "limits.max_connections >= 0"),
        (0 < lim.handshake_timeout <= 3600, "limits.handshake_timeout in (0, 3600] s"),
        (0 <= lim.max_gap_frames <= 10 ** 7, "limits.max_gap_frames in 0..10^7"),
        (m.order is None or 0 <= m.order <= wire.MAX_ORDER, f"model.order in 0..{wire.MAX_ORDER}"),
        ((m.noise_sd is None or m.noise_sd > 0) and (m.coef_var is None or m.coef_var > 0),
         "model.noise_sd and model.coef_var > 0"),
        (m.nu is None or m.nu > 0, "model.nu > 0"),
        (m.hazard is None or 0 < m.hazard < 1, "model.hazard in (0, 1)"),
        (m.lag is None or 0 <= m.lag <= lim.max_lag, "model.lag in 0..limits.max_lag"),
        (m.analysis_fps >= 0 and 0 < m.lag_s <= 60, "model.analysis_fps >= 0 and model.lag_s in (0, 60]"),
        (m.granularity in ("movements", "activities"), 'model.granularity is "movements" or "activities"'),
        (m.calibrate in ("auto", "never"), 'model.calibrate is "auto" or "never"'),
        (0 <= m.max_hypotheses <= lim.max_hypotheses, "model.max_hypotheses in 0..limits.max_hypotheses"),
        (cfg.checkpoint.every_frames >= 0 and cfg.checkpoint.every_seconds >= 0, "checkpoint.* >= 0"),
        (cfg.shutdown.drain_timeout >= 0, "shutdown.drain_timeout >= 0"),
        (min(cfg.recording.max_total_bytes, cfg.recording.max_files, cfg.recording.max_file_bytes) >= 0,
         "recording.* >= 0"),
        (cfg.log.level in ("debug", "info", "warning", "error"), "log.level is debug, info, warning or error"),
        (0 < cfg.events.threshold <= 1, "events.threshold in (0, 1]"),
        (cfg.events.policy in ("detector", "threshold"), 'events.policy is "detector" or "threshold"'),
        (0 <= cfg.events.keep_recent <= wire.MAX_EVENTS_IN_SNAPSHOT,
         f"events.keep_recent in 0..{wire.MAX_EVENTS_IN_SNAPSHOT}"),
        (cfg.heartbeat.interval > 0, "heartbeat.interval > 0"),
        (0 <= cfg.engine.workers <= 256, "engine.workers in 0..256"),
        (1 <= cfg.calibration.workers <= 64 and cfg.calibration.timeout_s > 0 and cfg.calibration.max_hold_s >= 0,
         "calibration.workers in 1..64, calibration.timeout_s > 0 and calibration.max_hold_s >= 0"),
        (0 <= cfg.metrics_port <= 65535, "metrics_port in 0..65535"),
        (1 <= cfg.shards.count <= MAX_SHARDS_ON_HOST, f"shards.count in 1..{MAX_SHARDS_ON_HOST}"),
        (cfg.shards.max_restarts >= 1 and cfg.shards.restart_window > 0,
         "shards.max_restarts >= 1 and shards.restart_window > 0"),
    ]
    for ok, what in checks:
        if not ok:
            raise ConfigError(f"invalid configuration: need {what}")
    for name in ("ingest", "publish", "control"):
        endpoint = getattr(cfg, name)
        if not endpoint.startswith(("tcp://", "ipc://", "inproc://")):
            raise ConfigError(f"{name}: {endpoint!r} is not a tcp://, ipc:// or inproc:// endpoint")
    return cfg


def config_from_dict(data: dict, source: str = "config") -> DaemonConfig:
    top, tables = {}, {}
    for key, value in data.items():
        if isinstance(value, dict):
            if key not in _TABLES:
                raise ConfigError(f"[{key}]: unknown table in {source} (known: {', '.join(sorted(_TABLES))})")
            tables[key] = _build(_TABLES[key], value, f"{key}.")
        else:
            top[key] = value
    base = _build(DaemonConfig, {}, "")
    top_fields = {f.name: f for f in fields(DaemonConfig) if f.name not in _TABLES}
    values = {}
    for key, value in top.items():
        if key not in top_fields:
            raise ConfigError(f"{key}: unknown setting in {source}")
        values[key] = _coerce("", key, value, str(top_fields[key].type))
    return _validate(replace(base, **values, **tables))


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> DaemonConfig:
    """Read `path` (TOML) if given, then apply `overrides` (flag name -> value; None values are ignored)."""
    data: dict = {}
    if path is not None:
        try:
            data = tomllib.loads(Path(path).read_text())
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read ({exc.strerror})") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    for key, value in (overrides or {}).items():
        if key not in _CLI_KEYS:
            raise ConfigError(f"{key}: not a command-line setting")
        if value is not None:
            if "." in key:
                table, name = key.split(".", 1)
                data.setdefault(table, {})[name] = value
            else:
                data[key] = value
    return config_from_dict(data, str(path) if path else "defaults")


#: The paper's priors at the input's own rate, with the lag and hazard a 120 Hz rig used to get: fixed settings,
#: no analysis-rate decimation, no self-calibration. For tests and benchmarks that pin the engine's numbers.
PAPER_DEFAULTS = ModelDefaults(order=3, noise_sd=0.05, coef_var=160.0, hazard=1.0 / 120.0, lag=30, analysis_fps=0.0,
                               calibrate="never")
