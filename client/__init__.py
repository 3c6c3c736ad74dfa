"""actseg.client: rig publishers, subscribers, replay, file readers, bridges and the command line.

    from actseg.client import RigPublisher, Subscriber, standing

The names below are imported on first use (PEP 562), so that `import actseg.client.cli` (every `actseg`
command, `--help` included) does not pay for ZeroMQ and the protocol codec before it needs them.
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "RigPublisher": "actseg.client.rig",
    "AsyncRigPublisher": "actseg.client.rig",
    "Subscriber": "actseg.client.subscriber",
    "AsyncSubscriber": "actseg.client.subscriber",
    "SequenceGap": "actseg.client.subscriber",
    "ControlClient": "actseg.client.control",
    "AsyncControlClient": "actseg.client.control",
    "ShardedControlClient": "actseg.client.sharded_control",
    "AsyncShardedControlClient": "actseg.client.sharded_control",
    "ShardSet": "actseg.protocol.shards",
    "DaemonError": "actseg.client.errors",
    "DaemonTimeout": "actseg.client.errors",
    "ShardUnavailable": "actseg.client.errors",
    "ShardConflict": "actseg.client.errors",
    "DaemonProcess": "actseg.client.daemon_process",
    "standing": "actseg.client.boundary_events",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'actseg.client' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))
