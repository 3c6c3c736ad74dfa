"""Field kinds of protocol v1: how each field is validated on decode and written on encode.

A kind's `check(value, name)` returns the normalised Python value or raises ProtocolError; `encode(value)` returns
what msgpack writes. Encoding is canonical (one byte sequence per message), which is what lets the golden
vectors be compared byte for byte: floats always as float64, arrays always as a map {dtype, shape, data} in that
order, optional fields always present (nil when absent).
"""
from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from actseg.protocol import limits
from actseg.protocol.errors import ErrorCode, ProtocolError


# The finite-ness checks use x.dot(x) (one BLAS call, cheaper than isfinite().all()); hostile values overflow it
# to inf, which is the intended signal, so numpy's warning about it is noise.
warnings.filterwarnings("ignore", message="(overflow|invalid value) encountered in dot", category=RuntimeWarning,
                        module=r"actseg\.protocol\.")


def _fail(code: ErrorCode, name: str, what: str):
    raise ProtocolError(code, f"field {name!r}: {what}")


def _type_name(value: Any) -> str:
    return type(value).__name__


class Kind:
    nullable = False

    def check(self, value: Any, name: str) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    def encode(self, value: Any) -> Any:
        return value


@dataclass(frozen=True)
class Int(Kind):
    lo: int = 0
    hi: int = limits.MAX_COUNTER

    def check(self, value, name):
        if type(value) is not int:  # bool is an int subclass: refuse it explicitly
            _fail(ErrorCode.WRONG_TYPE, name, f"expected an integer, got {_type_name(value)}")
        if not self.lo <= value <= self.hi:
            _fail(ErrorCode.OUT_OF_RANGE, name, f"{value} not in [{self.lo}, {self.hi}]")
        return value

    def encode(self, value):
        return int(value)


@dataclass(frozen=True)
class Float(Kind):
    """A finite float64 in [lo, hi] (or (lo, hi) when open). Integers are accepted: some encoders write 1.0 as 1."""
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    allow_nan: bool = False

    def check(self, value, name):
        if type(value) is int:
            value = float(value)
        elif type(value) is not float:
            _fail(ErrorCode.WRONG_TYPE, name, f"expected a float, got {_type_name(value)}")
        if math.isnan(value):
            if self.allow_nan:
                return value
            _fail(ErrorCode.BAD_VALUE, name, "NaN is not allowed")
        if math.isinf(value):
            _fail(ErrorCode.BAD_VALUE, name, "must be finite")
        if value < self.lo or value > self.hi or (self.lo_open and value == self.lo) or (
                self.hi_open and value == self.hi):
            lb, rb = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
            _fail(ErrorCode.OUT_OF_RANGE, name, f"{value!r} not in {lb}{self.lo}, {self.hi}{rb}")
        return value

    def encode(self, value):
        return float(value)


@dataclass(frozen=True)
class Bool(Kind):
    def check(self, value, name):
        if type(value) is not bool:
            _fail(ErrorCode.WRONG_TYPE, name, f"expected a boolean, got {_type_name(value)}")
        return value


@dataclass(frozen=True)
class Str(Kind):
    """A string matching `pattern` (full match); `max_len` is checked first so the regex never sees a huge input."""
    pattern: re.Pattern | None = None
    max_len: int = limits.MAX_NAME
    printable: bool = False

    def check(self, value, name):
        if type(value) is not str:
            _fail(ErrorCode.WRONG_TYPE, name, f"expected a string, got {_type_name(value)}")
        if len(value) > self.max_len:
            _fail(ErrorCode.LIMIT_EXCEEDED, name, f"string of {len(value)} characters exceeds {self.max_len}")
        if self.pattern is not None and not self.pattern.fullmatch(value):
            _fail(ErrorCode.OUT_OF_RANGE, name, f"{value[:80]!r} does not match {self.pattern.pattern}")
        if self.printable and not all(" " <= c <= "~" for c in value):
            _fail(ErrorCode.OUT_OF_RANGE, name, "only printable ASCII characters are allowed")
        return value


@dataclass(frozen=True)
class Optional(Kind):
    inner: Kind = None
    nullable = True

    def check(self, value, name):
        return None if value is None else self.inner.check(value, name)

    def encode(self, value):
        return None if value is None else self.inner.encode(value)


@dataclass(frozen=True)
class StrList(Kind):
    item: Str = None
    max_items: int = limits.MAX_DIMS

    def check(self, value, name):
        if type(value) is not list:
            _fail(ErrorCode.WRONG_TYPE, name, f"expected an array, got {_type_name(value)}")
        if len(value) > self.max_items:
            _fail(ErrorCode.LIMIT_EXCEEDED, name, f"{len(value)} items exceed {self.max_items}")
        return [self.item.check(v, f"{name}[{i}]") for i, v in enumerate(value)]

    def encode(self, value):
        return list(value)


_WIRE_DTYPES = {"<f8": np.dtype("<f8"), "<f4": np.dtype("<f4")}


@dataclass(frozen=True)
class Array(Kind):
    """An n-dimensional numeric array as {dtype: "<f8", shape: [..], data: raw little-endian bytes}.

    `ndims` lists the allowed numbers of dimensions; `dtypes` the allowed wire dtypes; `max_rows` bounds the
    first dimension, `max_cols` the second, and `max_values` the product. Finite-ness: `nan`/`inf` say whether
    NaN and infinities may appear.
    """
    dtypes: tuple = ("<f8",)
    ndims: tuple = (1,)
    max_rows: int = limits.MAX_BATCH_FRAMES
    max_cols: int = limits.MAX_DIMS + 1
    max_values: int = limits.MAX_BATCH_VALUES
    nan: bool = False
    inf: bool = False
    min_rows: int = 1

    def check(self, value, name):
        # Hot path (every `frames` message): plain comparisons, no generators, one numpy reduction.
        if type(value) is not dict:
            _fail(ErrorCode.WRONG_TYPE, name, f"expected an array map {{dtype, shape, data}}, got {_type_name(value)}")
        if len(value) != 3:
            _fail(ErrorCode.BAD_ARRAY, name, "an array map has exactly the keys dtype, shape, data")
        dtype, shape, data = value.get("dtype"), value.get("shape"), value.get("data")
        dt = _WIRE_DTYPES.get(dtype) if type(dtype) is str and dtype in self.dtypes else None
        if dt is None:
            _fail(ErrorCode.BAD_ARRAY, name, f"dtype {str(dtype)[:16]!r} not one of {list(self.dtypes)}")
        if type(shape) is not list or len(shape) not in self.ndims:
            _fail(ErrorCode.BAD_ARRAY, name, f"shape must be a list of {' or '.join(map(str, self.ndims))} integers")
        rows = shape[0]
        cols = shape[1] if len(shape) == 2 else 1
        if type(rows) is not int or type(cols) is not int:
            _fail(ErrorCode.BAD_ARRAY, name, "shape entries must be integers")
        if type(data) is not bytes:
            _fail(ErrorCode.WRONG_TYPE, name, f"data must be binary, got {_type_name(data)}")
        if rows < self.min_rows or rows > self.max_rows:
            _fail(ErrorCode.LIMIT_EXCEEDED if rows > self.max_rows else ErrorCode.BAD_ARRAY, name,
                  f"{rows} rows not in [{self.min_rows}, {self.max_rows}]")
        if cols < 1 or cols > self.max_cols:
            _fail(ErrorCode.LIMIT_EXCEEDED if cols > self.max_cols else ErrorCode.BAD_ARRAY, name,
                  f"{cols} columns not in [1, {self.max_cols}]")
        count = rows * cols
        if count > self.max_values:
            _fail(ErrorCode.LIMIT_EXCEEDED, name, f"{count} values exceed {self.max_values}")
        if len(data) != count * dt.itemsize:
            _fail(ErrorCode.BAD_ARRAY, name, f"{len(data)} bytes do not hold shape {shape} of {dtype}")
        flat = np.frombuffer(data, dtype=dt)
        # sum of squares is finite iff every value is finite (barring overflow, which takes the exact path)
        if not (self.nan and self.inf) and not math.isfinite(flat.dot(flat)):
            if not self.nan and np.isnan(flat).any():
                _fail(ErrorCode.BAD_VALUE, name, "NaN values are not allowed")
            if not self.inf and np.isinf(flat).any():
                _fail(ErrorCode.BAD_VALUE, name, "infinite values are not allowed")
        return flat.reshape(rows, cols) if len(shape) == 2 else flat

    def encode(self, value):
        arr = np.asarray(value)
        # float32 stays float32 where allowed (half the bytes for rigs that capture in single precision)
        wire = "<f4" if arr.dtype == np.float32 and "<f4" in self.dtypes else self.dtypes[0]
        arr = np.ascontiguousarray(arr, dtype=_WIRE_DTYPES[wire])
        return {"dtype": wire, "shape": list(arr.shape), "data": arr.tobytes()}


@dataclass(frozen=True)
class FloatOrArray(Kind):
    """A scalar float, or a per-channel 1-D float64 array (e.g. noise_sd)."""
    scalar: Float = None
    array: Array = None

    def check(self, value, name):
        if type(value) is dict:
            arr = self.array.check(value, name)
            lo = self.scalar.lo
            if (arr <= lo).any() if self.scalar.lo_open else (arr < lo).any():
                _fail(ErrorCode.OUT_OF_RANGE, name, f"every value must be {'>' if self.scalar.lo_open else '>='} {lo}")
            return arr
        return self.scalar.check(value, name)

    def encode(self, value):
        if isinstance(value, np.ndarray) and value.ndim >= 1:
            return self.array.encode(value)
        return self.scalar.encode(value)


@dataclass(frozen=True)
class Record(Kind):
    """A nested map with its own fixed fields (used for list and snapshot entries)."""
    fields: tuple = ()

    def check(self, value, name):
        if type(value) is not dict:
            _fail(ErrorCode.WRONG_TYPE, name, f"expected a map, got {_type_name(value)}")
        out = {}
        for f in self.fields:
            if f.name in value:
                out[f.name] = f.kind.check(value[f.name], f"{name}.{f.name}")
            elif f.required:
                _fail(ErrorCode.MISSING_FIELD, f"{name}.{f.name}", "required")
            else:
                out[f.name] = f.default
        if len(out) != len(value):
            extra = sorted(k for k in value if k not in out)[:3]
            _fail(ErrorCode.UNKNOWN_FIELD, name, f"unknown keys {extra}")
        return out

    def encode(self, value):
        return {f.name: f.kind.encode(value.get(f.name, f.default)) for f in self.fields}


@dataclass(frozen=True)
class RecordList(Kind):
    record: Record = None
    max_items: int = limits.MAX_EVENTS_IN_SNAPSHOT

    def check(self, value, name):
        if type(value) is not list:
            _fail(ErrorCode.WRONG_TYPE, name, f"expected an array, got {_type_name(value)}")
        if len(value) > self.max_items:
            _fail(ErrorCode.LIMIT_EXCEEDED, name, f"{len(value)} items exceed {self.max_items}")
        return [self.record.check(v, f"{name}[{i}]") for i, v in enumerate(value)]

    def encode(self, value):
        return [self.record.encode(v) for v in value]


@dataclass(frozen=True)
class Field:
    name: str
    kind: Kind
    required: bool = True
    default: Any = None


# Shared kinds, so one limit is defined once.
STREAM_ID = Str(pattern=limits.STREAM_ID_RE, max_len=64)
NAME = Str(pattern=limits.NAME_RE, max_len=limits.MAX_NAME)
TEXT = Str(max_len=limits.MAX_MESSAGE_TEXT)
CHANNEL = Str(pattern=re.compile(r".+", re.S), max_len=limits.MAX_CHANNEL_NAME, printable=True)
COUNTER = Int(0, limits.MAX_COUNTER)
SEQ = Int(0, limits.MAX_COUNTER)
INCARNATION = Int(1, 2**53 - 1)   # which opening of a stream id (protocol/incarnation.py)
DIMS = Int(1, limits.MAX_DIMS)
LAG = Int(0, limits.MAX_LAG)
