"""A JSON description of a decoded message, for golden vectors and for humans (`repr` of arrays is useless).

Arrays become {"dtype", "shape", "values"} with values flattened in C order; non-finite floats are the strings
"NaN", "Infinity", "-Infinity" (JSON has no literals for them).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from actseg.protocol.limits import SCHEMA_VERSION
from actseg.protocol.messages import Message


def _float(x: float) -> Any:
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "Infinity" if x > 0 else "-Infinity"
    return x


def _value(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return {"dtype": v.dtype.newbyteorder("<").str, "shape": list(v.shape),
                "values": [_float(float(e)) for e in v.ravel()]}
    if isinstance(v, float):
        return _float(v)
    if isinstance(v, list):
        return [_value(e) for e in v]
    if isinstance(v, dict):
        return {k: _value(e) for k, e in v.items()}
    return v


def describe(msg: Message) -> dict[str, Any]:
    out = {"v": SCHEMA_VERSION, "type": msg.TYPE}
    for f in msg.FIELDS:
        out[f.name] = _value(getattr(msg, f.name))
    return out
