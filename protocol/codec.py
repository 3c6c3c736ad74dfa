"""Encoding and decoding of protocol v1 messages (msgpack).

`decode` turns arbitrary bytes into a validated Message or raises ProtocolError: never anything else, whatever
the input (a fuzz test holds it to that). `encode` validates too and writes the canonical byte form: keys in
schema order (`v`, `type`, then the message's fields), every field present, floats as float64.
"""
from __future__ import annotations

import math
from typing import Mapping

import msgpack
import numpy as np

from actseg.protocol import limits
from actseg.protocol.errors import ErrorCode, ProtocolError
from actseg.protocol.messages import ALL, Frames, Message, Update

_ABSENT = object()
_MAX_NESTED_ITEMS = 64 * 1024   # msgpack arrays/maps; frames need a handful, lists of streams a few thousand


def _no_ext(code, data):
    raise ProtocolError(ErrorCode.WRONG_TYPE, f"msgpack extension type {code} is not used by this protocol")


def _unpack(data: bytes):
    return msgpack.unpackb(data, raw=False, strict_map_key=True, use_list=True, ext_hook=_no_ext,
                           max_array_len=_MAX_NESTED_ITEMS, max_map_len=_MAX_NESTED_ITEMS,
                           timestamp=0)


def decode(data: bytes | bytearray | memoryview, allowed: Mapping[str, type[Message]] = ALL) -> Message:
    """Decode and validate one message; `allowed` restricts the types (e.g. messages.INGEST on the ingest socket)."""
    try:
        return _decode(data, allowed)
    except ProtocolError:
        raise
    except Exception as exc:  # a bug in a check must still surface as a typed protocol error, not a crash
        raise ProtocolError(ErrorCode.MALFORMED, f"undecodable message ({type(exc).__name__})") from None


def peek_reference(data) -> tuple[str | None, str | None, int | None]:
    """Best effort, for error replies: the `type`, `stream` and `counter` of a message that failed to decode
    (each None unless present and well-formed), so the sender can tell which of its messages was refused."""
    try:
        if len(data) > limits.MAX_MESSAGE_BYTES:
            return None, None, None
        obj = _unpack(data)
    except Exception:
        return None, None, None
    if type(obj) is not dict:
        return None, None, None
    kind, stream, counter = obj.get("type"), obj.get("stream"), obj.get("counter")
    kind = kind if type(kind) is str and limits.NAME_RE.fullmatch(kind) else None
    stream = stream if type(stream) is str and limits.STREAM_ID_RE.fullmatch(stream) else None
    counter = counter if type(counter) is int and 0 <= counter <= limits.MAX_COUNTER else None
    return kind, stream, counter


def _decode(data, allowed) -> Message:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(ErrorCode.MALFORMED, f"expected bytes, got {type(data).__name__}")
    if len(data) > limits.MAX_MESSAGE_BYTES:
        raise ProtocolError(ErrorCode.TOO_LARGE, f"{len(data)} bytes exceed {limits.MAX_MESSAGE_BYTES}")
    try:
        obj = _unpack(data)
    except ProtocolError:
        raise
    except UnicodeDecodeError:
        raise ProtocolError(ErrorCode.WRONG_TYPE, "a string is not valid UTF-8") from None
    except Exception as exc:  # msgpack's ExtraData, FormatError, StackError, ValueError (truncated), TypeError...
        raise ProtocolError(ErrorCode.MALFORMED, f"not a msgpack message ({type(exc).__name__})") from None
    if type(obj) is not dict:
        raise ProtocolError(ErrorCode.NOT_A_MAP, f"a message is a map, got {type(obj).__name__}")
    version = obj.get("v")
    if type(version) is not int or version != limits.SCHEMA_VERSION:
        raise ProtocolError(ErrorCode.UNSUPPORTED_VERSION,
                            f"schema version {str(version)[:20]!r} not supported (this peer speaks v{limits.SCHEMA_VERSION})")
    type_name = obj.get("type")
    if type_name == "frames" and allowed.get("frames") is Frames:
        fast = _frames_fast(obj)
        if fast is not None:
            return fast
    elif type_name == "update" and allowed.get("update") is Update:
        fast = _update_fast(obj)
        if fast is not None:
            return fast
    cls = allowed.get(type_name) if type(type_name) is str else None
    if cls is None:
        shown = type_name[:limits.MAX_NAME] if type(type_name) is str else type(type_name).__name__
        raise ProtocolError(ErrorCode.UNKNOWN_TYPE, f"message type {shown!r} not accepted here")
    values = []
    present = 2  # v, type
    for f in cls.FIELDS:
        value = obj.get(f.name, _ABSENT)
        if value is not _ABSENT:
            values.append(f.kind.check(value, f.name))
            present += 1
        elif f.required:
            raise ProtocolError(ErrorCode.MISSING_FIELD, f"{cls.TYPE}: field {f.name!r} is required")
        else:
            default = f.default
            values.append(list(default) if type(default) is list else default)
    if len(obj) != present:
        names = {f.name for f in cls.FIELDS}
        extra = sorted(str(k)[:32] for k in obj if k not in ("v", "type") and k not in names)
        raise ProtocolError(ErrorCode.UNKNOWN_FIELD, f"{cls.TYPE}: unknown fields {extra[:3]}")
    msg = cls(*values)
    msg.validate()
    return msg


_F8 = np.dtype("<f8")
_ROW_DTYPES = {"<f8": _F8, "<f4": np.dtype("<f4")}
_STREAM_MATCH = limits.STREAM_ID_RE.fullmatch


def _frames_fast(obj: dict) -> Frames | None:
    """The common `frames` message, validated with inline checks (it is most of the daemon's input).

    Accepts a subset of what the generic path accepts; anything unusual returns None, and the generic path then
    gives the precise error. tests/test_protocol_fuzz.py checks the two agree.
    """
    if len(obj) != 6:
        return None
    stream, counter, ts, x = obj.get("stream"), obj.get("counter"), obj.get("ts"), obj.get("x")
    if type(stream) is not str or len(stream) > 64 or _STREAM_MATCH(stream) is None:
        return None
    if type(counter) is not int or counter < 0 or type(ts) is not dict or type(x) is not dict:
        return None
    if len(ts) != 3 or len(x) != 3 or ts.get("dtype") != "<f8":
        return None
    ts_shape, ts_data, x_shape, x_data = ts.get("shape"), ts.get("data"), x.get("shape"), x.get("data")
    x_dtype = _ROW_DTYPES.get(x.get("dtype")) if type(x.get("dtype")) is str else None
    if x_dtype is None or type(ts_shape) is not list or type(x_shape) is not list or len(ts_shape) != 1 \
            or len(x_shape) != 2 or type(ts_data) is not bytes or type(x_data) is not bytes:
        return None
    n, rows, cols = ts_shape[0], x_shape[0], x_shape[1]
    if type(n) is not int or type(rows) is not int or type(cols) is not int or n != rows or n < 1 \
            or n > limits.MAX_BATCH_FRAMES or cols < 1 or cols > limits.MAX_DIMS \
            or n * cols > limits.MAX_BATCH_VALUES or counter + n - 1 > limits.MAX_COUNTER:
        return None
    if len(ts_data) != 8 * n or len(x_data) != n * cols * x_dtype.itemsize:
        return None
    ts_arr = np.frombuffer(ts_data, dtype=_F8)
    x_flat = np.frombuffer(x_data, dtype=x_dtype)
    if not math.isfinite(ts_arr.dot(ts_arr)) or not math.isfinite(x_flat.dot(x_flat)):
        return None  # NaN frames are legal: the generic path sorts NaN (allowed) from inf (refused)
    return Frames(stream, counter, ts_arr, x_flat.reshape(rows, cols))


def _f8_array(a, max_rows: int, max_cols: int):
    """(array, rows, cols) of a well-formed <f8 array map of 1 or 2 dims without infinities, else None."""
    if type(a) is not dict or len(a) != 3 or a.get("dtype") != "<f8":
        return None
    shape, data = a.get("shape"), a.get("data")
    if type(shape) is not list or type(data) is not bytes or not 1 <= len(shape) <= 2:
        return None
    rows = shape[0]
    cols = shape[1] if len(shape) == 2 else 1
    if type(rows) is not int or type(cols) is not int or not 1 <= rows <= max_rows or not 1 <= cols <= max_cols \
            or rows * cols > limits.MAX_BATCH_VALUES or len(data) != 8 * rows * cols:
        return None
    flat = np.frombuffer(data, dtype=_F8)
    if not math.isfinite(flat.dot(flat)):
        return None      # NaN is allowed here, inf is not: the generic path tells them apart
    return (flat.reshape(rows, cols) if len(shape) == 2 else flat), rows, len(shape)


def _update_fast(obj: dict) -> Update | None:
    """The common `update` message (most of a subscriber's input), as _frames_fast; None = use the generic path."""
    if len(obj) != 8:
        return None
    stream, seq, frame, lag = obj.get("stream"), obj.get("seq"), obj.get("frame"), obj.get("lag")
    if type(stream) is not str or len(stream) > 64 or _STREAM_MATCH(stream) is None:
        return None
    if type(seq) is not int or type(frame) is not int or type(lag) is not int or not 0 <= seq <= limits.MAX_COUNTER \
            or not 0 <= frame <= limits.MAX_COUNTER or not 0 <= lag <= limits.MAX_LAG:
        return None
    p = _f8_array(obj.get("p"), limits.MAX_BATCH_FRAMES, limits.MAX_LAG + 1)
    ts = _f8_array(obj.get("ts"), limits.MAX_BATCH_FRAMES, 1)
    if p is None or ts is None or ts[2] != 1 or ts[1] != p[1] or (p[2] == 2 and p[0].shape[1] != lag + 1):
        return None
    return Update(stream, seq, frame, lag, p[0], ts[0])


def to_wire(msg: Message) -> dict:
    """The canonical msgpack-ready map of a message (validated by round-tripping through the field checks)."""
    out = {"v": limits.SCHEMA_VERSION, "type": msg.TYPE}
    for f in msg.FIELDS:
        out[f.name] = f.kind.encode(getattr(msg, f.name))
    return out


def encode(msg: Message, validate: bool = True) -> bytes:
    """Canonical bytes of `msg`. With validate=True (default) the encoded form is checked exactly as decode
    would check it, so a peer never receives a message it must refuse."""
    wire = to_wire(msg)
    if validate:
        type(msg)(*[f.kind.check(wire[f.name], f.name) for f in msg.FIELDS]).validate()
    data = msgpack.packb(wire, use_bin_type=True, use_single_float=False)
    if len(data) > limits.MAX_MESSAGE_BYTES:
        raise ProtocolError(ErrorCode.TOO_LARGE, f"{len(data)} bytes exceed {limits.MAX_MESSAGE_BYTES}")
    return data


_packb = msgpack.Packer(use_bin_type=True, use_single_float=False, autoreset=True).pack


def encode_update(stream: str, seq: int, frame: int, lag: int, p: np.ndarray, ts: np.ndarray) -> bytes:
    """Canonical bytes of an `update` message, equal to encode(Update(...)), for the daemon's hot path.

    The caller guarantees p float64 C-contiguous (n,) or (n, lag+1) and ts float64 (n,)."""
    return _packb({"v": limits.SCHEMA_VERSION, "type": "update", "stream": stream, "seq": seq, "frame": frame,
                   "lag": lag, "p": {"dtype": "<f8", "shape": list(p.shape), "data": p.tobytes()},
                   "ts": {"dtype": "<f8", "shape": [ts.shape[0]], "data": ts.tobytes()}})


def encode_frames(stream: str, counter: int, ts: np.ndarray, x: np.ndarray) -> bytes:
    """Canonical bytes of a `frames` message, equal to encode(Frames(...)), for the rig's hot path.

    The caller (RigPublisher) guarantees the shapes: ts float64 (n,), x float64 or float32 (n, L), C-contiguous,
    little-endian, and a valid stream id; values are not checked here (the daemon checks them).
    """
    rows, cols = x.shape
    return _packb({"v": limits.SCHEMA_VERSION, "type": "frames", "stream": stream, "counter": counter,
                   "ts": {"dtype": "<f8", "shape": [rows], "data": ts.tobytes()},
                   "x": {"dtype": "<f4" if x.dtype == np.float32 else "<f8", "shape": [rows, cols],
                         "data": x.tobytes()}})
