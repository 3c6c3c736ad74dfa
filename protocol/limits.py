"""Size and range limits of protocol v1. Every field is bounded, so a peer's memory use per message is too.

The daemon sets ZMQ_MAXMSGSIZE to MAX_MESSAGE_BYTES, so oversize messages are dropped by libzmq before they are
ever buffered; the codec checks again for transports that do not.
"""
from __future__ import annotations

import re

SCHEMA_VERSION = 1                 # the `v` field: schema major version

MAX_MESSAGE_BYTES = 4 * 1024 * 1024
STREAM_ID_RE = re.compile(r"[A-Za-z0-9_.\-]{1,64}")   # also the PUB topic, so no separators or wildcards
MAX_DIMS = 512
MAX_CHANNEL_NAME = 64              # printable ASCII (0x20..0x7e), at least one character
MAX_BATCH_FRAMES = 4096            # frames in one `frames` / `update` message
MAX_BATCH_VALUES = 262_144         # n * L in one message (2 MiB of float64)
MAX_COUNTER = 2**63 - 1            # frame counters and sequence numbers are non-negative int64
MAX_ORDER = 8                      # polynomial order of the segment model
MAX_LAG = 1024                     # frames
MAX_DECIMATION = 1000              # input frames per analysis frame
MAX_HYPOTHESES = 65_536
MAX_MESSAGE_TEXT = 1024            # human-readable error messages
MAX_NAME = 64                      # `profile`, `granularity`, reason strings, type names
NAME_RE = re.compile(r"[a-z0-9_\-]{1,64}")
MAX_EVENTS_IN_SNAPSHOT = 1024
MAX_STREAMS_IN_LIST = 4096
MIN_DT, MAX_DT = 1e-6, 3600.0      # seconds between frames
MAX_DAEMON_TEXT = 256              # free-text fields in status replies (version strings)
MAX_ARRAY_DIMS = 2                 # arrays on the wire are 1-D or 2-D
# Work and output bounds (SPEC.md, "Work and output bounds"): a stream takes a `frames` message in slices of at
# most this much engine work (units of about 1 ns of a core: service/stream/work_bounds.py) and publishes no
# `update` larger than MAX_UPDATE_BYTES. Constants of the protocol, not of a daemon: `replay --local` cuts the
# same slices.
MAX_SLICE_WORK = 2_000_000
MAX_FRAME_WORK = 8 * MAX_SLICE_WORK   # one analysis frame (a slice holds at least one): beyond, `open` is refused
MAX_UPDATE_BYTES = 64 * 1024
