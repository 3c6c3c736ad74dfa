"""`--shards TEXT` and ACTSEG_SHARDS: the commands that talk to daemons (replay, watch, streams, bridge lsl) talk to
a shard set instead of one daemon.

The text form is protocol/SPEC.md's ("Shards"): daemons separated by commas, each `tcp://HOST:PORT` (its ingest
endpoint; publish and control on PORT+1 and PORT+2) or `INGEST|PUBLISH|CONTROL`, with at most one `{A..B}` range
per entry, then `;grown_from=K` for a set that grew from K shards while streams stayed open. --shards wins; ACTSEG_SHARDS applies when a command is given neither --shards nor an endpoint of one
daemon (--to, --from, --control), so that one exported variable points every command at the fleet.
"""
from __future__ import annotations

import os

ENV = "ACTSEG_SHARDS"

HELP = (f"a shard set instead of one daemon (default: ${ENV} when no endpoint is given): daemons separated by "
        "commas, each tcp://HOST:PORT (ingest; publish and control on PORT+1, PORT+2) or INGEST|PUBLISH|CONTROL; "
        "tcp://actseg-{0..2}.actseg:5555 is three; append ;grown_from=K after growing from K shards while "
        "streams stayed open")


class ShardOptionError(ValueError):
    """--shards together with a single daemon's endpoint, or a shard set that does not parse."""


def add_shards_option(parser, what: str) -> None:
    """--shards TEXT on `parser`; `what` says what the command does with the shards (in its help)."""
    parser.add_argument("--shards", metavar="TEXT", default=None, help=f"{HELP}; {what}")


def shards_from_args(args, *endpoint_flags: str):
    """The ShardSet to use, or None for one daemon: --shards, else ACTSEG_SHARDS when none of `endpoint_flags`
    (argument names such as "to", "from_") was given. ShardOptionError for --shards with such a flag too, or text
    that is not a shard set."""
    from actseg.protocol.shards import ShardSet, ShardSetError

    given = [f"--{name.rstrip('_').replace('_', '-')}" for name in endpoint_flags
             if getattr(args, name, None) is not None]
    text = getattr(args, "shards", None)
    if text is not None and given:
        raise ShardOptionError(f"give --shards or {' / '.join(given)}, not both")
    if text is None and not given:
        text = os.environ.get(ENV) or None
    if text is None:
        return None
    try:
        return ShardSet.parse(text)
    except ShardSetError as exc:
        source = "--shards" if getattr(args, "shards", None) is not None else ENV
        raise ShardOptionError(f"{source}: {exc}") from None
