"""A tiny TOML writer for profiles (Python reads TOML with tomllib but cannot write it; the subset we need is
small enough not to justify a dependency).

Supported values: str, bool, int, float (inf/nan spelled as TOML does), lists of those and nested lists
(the evidence surface), and dicts as [tables] / [a.b] sub-tables. None means "not set": the key is left out
(TOML has no null). Keys are written bare when they are bare-key safe, else quoted.
"""
from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else _string(k)


def _string(s: str) -> str:
    out = s.replace("\\", "\\\\").replace('"', '\\"')
    out = "".join(c if c >= " " or c == "\t" else f"\\u{ord(c):04x}" for c in out)
    return f'"{out}"'


def _float(x: float) -> str:
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    text = repr(float(x))
    # repr gives '1e-05' or '3.0'; TOML wants a digit on both sides of '.', which repr always has.
    return text


def value(v: Any) -> str:
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return _float(float(v))
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as a TOML value")


def dumps(data: dict, header: str = "") -> str:
    """TOML text for a dict of scalars/lists and (nested) dict tables."""
    lines: list[str] = [f"# {line}" if line else "#" for line in header.splitlines()]
    _table(data, [], lines)
    return "\n".join(lines).strip("\n") + "\n"


def _table(data: dict, path: list[str], lines: list[str]) -> None:
    scalars = {k: v for k, v in data.items() if not isinstance(v, dict) and v is not None}
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    if path and scalars:   # an empty table is left out (reading it back gives the same defaults)
        lines.append("")
        lines.append("[" + ".".join(_key(p) for p in path) + "]")
    for k, v in scalars.items():
        lines.append(f"{_key(k)} = {value(v)}")
    for k, v in tables.items():
        _table(v, path + [k], lines)
