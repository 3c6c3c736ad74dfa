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
from actseg.protocol.fields import INCARNATION
from actseg.protocol.messages import ALL, Frames, Message, Update

_ABSENT = object()
_SCHEMA_VERSION = limits.SCHEMA_VERSION
_MAX_NESTED_ITEMS = 64 * 1024   # msgpack arrays/maps; frames need a handful, lists of streams a few thousand


def _no_ext(code, data):
    raise ProtocolError(ErrorCode.WRONG_TYPE, f"msgpack extension type {code} is not used by this protocol")


_unpackb = msgpack.unpackb
_MAX_MESSAGE_BYTES = limits.MAX_MESSAGE_BYTES


def _unpack(data: bytes):
    """msgpack -> Python objects, with the options (and size limits) every decode uses."""
    return _unpackb(data, raw=False, strict_map_key=True, use_list=True, ext_hook=_no_ext,
                    max_array_len=_MAX_NESTED_ITEMS, max_map_len=_MAX_NESTED_ITEMS, timestamp=0)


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
    if type(data) is not bytes and not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(ErrorCode.MALFORMED, f"expected bytes, got {type(data).__name__}")
    if len(data) > _MAX_MESSAGE_BYTES:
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
    if version != _SCHEMA_VERSION or type(version) is not int:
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
_frombuffer = np.frombuffer
_MAX_FRAMES, _MAX_DIMS, _MAX_VALUES = limits.MAX_BATCH_FRAMES, limits.MAX_DIMS, limits.MAX_BATCH_VALUES
_MAX_COUNTER, _MAX_LAG, _MAX_DECIMATION = limits.MAX_COUNTER, limits.MAX_LAG, limits.MAX_DECIMATION
_MAX_INCARNATION = INCARNATION.hi
_valid_streams: set[str] = set()     # stream ids that passed STREAM_ID_RE (a set lookup is ~8x cheaper)


def _stream_ok(stream) -> bool:
    if type(stream) is not str:
        return False
    if stream in _valid_streams:
        return True
    if len(stream) > 64 or _STREAM_MATCH(stream) is None:
        return False
    if len(_valid_streams) >= 512:      # bounded (~45 kB): a peer cycling through ids cannot grow it
        _valid_streams.clear()
    _valid_streams.add(stream)
    return True


def _finite(data: bytes, itemsize: int, flat: np.ndarray) -> bool:
    """Whether every little-endian float in `data` (= flat) is finite, exactly.

    A float is NaN or infinite only if its exponent bits are all ones, so its top byte (sign + high exponent bits)
    is 0x7f or 0xff. The top bytes are a strided slice and two byte searches: ~3x cheaper than a numpy reduction
    at one frame. Only when some top byte has that value (NaN frames, or |x| >= 2**1009, float32 2**127) does the
    sum of squares decide (inf or NaN iff some value is, barring overflow, which then takes the generic path)."""
    top = data[itemsize - 1::itemsize]
    if 0x7f not in top and 0xff not in top:
        return True
    return math.isfinite(flat.dot(flat))


def _frames_fast(obj: dict) -> Frames | None:
    """The common `frames` message, validated with inline checks (it is most of the daemon's input).

    Accepts a subset of what the generic path accepts; anything unusual returns None, and the generic path then
    gives the precise error. tests/protocol/test_protocol_fuzz.py checks the two agree.
    """
    if len(obj) != 6:
        return None
    stream, counter, ts, x = obj.get("stream"), obj.get("counter"), obj.get("ts"), obj.get("x")
    if type(counter) is not int or counter < 0 or type(ts) is not dict or type(x) is not dict \
            or len(ts) != 3 or len(x) != 3 or ts.get("dtype") != "<f8" or not _stream_ok(stream):
        return None
    ts_shape, ts_data, x_shape, x_data, x_dtype = ts.get("shape"), ts.get("data"), x.get("shape"), x.get("data"), \
        x.get("dtype")
    x_dtype = _ROW_DTYPES.get(x_dtype) if type(x_dtype) is str else None
    if x_dtype is None or type(ts_shape) is not list or type(x_shape) is not list or len(ts_shape) != 1 \
            or len(x_shape) != 2 or type(ts_data) is not bytes or type(x_data) is not bytes:
        return None
    n, rows, cols = ts_shape[0], x_shape[0], x_shape[1]
    if type(n) is not int or type(rows) is not int or type(cols) is not int or n != rows or n < 1 \
            or n > _MAX_FRAMES or cols < 1 or cols > _MAX_DIMS or n * cols > _MAX_VALUES \
            or counter + n - 1 > _MAX_COUNTER:
        return None
    size = x_dtype.itemsize
    if len(ts_data) != 8 * n or len(x_data) != n * cols * size:
        return None
    ts_arr = _frombuffer(ts_data, _F8)
    x_flat = _frombuffer(x_data, x_dtype)
    if not _finite(ts_data, 8, ts_arr) or not _finite(x_data, size, x_flat):
        return None  # NaN frames are legal: the generic path sorts NaN (allowed) from inf (refused)
    return Frames(stream, counter, ts_arr, x_flat.reshape(rows, cols))


def _f8_array(a, max_rows: int, max_cols: int):
    """(array, rows, ndim) of a well-formed <f8 array map of 1 or 2 dims without infinities, else None."""
    if type(a) is not dict or len(a) != 3 or a.get("dtype") != "<f8":
        return None
    shape, data = a.get("shape"), a.get("data")
    if type(shape) is not list or type(data) is not bytes:
        return None
    ndim = len(shape)
    if ndim == 1:
        rows, cols = shape[0], 1
    elif ndim == 2:
        rows, cols = shape
    else:
        return None
    if type(rows) is not int or type(cols) is not int or not 1 <= rows <= max_rows or not 1 <= cols <= max_cols \
            or rows * cols > _MAX_VALUES or len(data) != 8 * rows * cols:
        return None
    flat = _frombuffer(data, _F8)
    if not _finite(data, 8, flat):
        return None      # NaN is allowed here, inf is not: the generic path tells them apart
    return (flat.reshape(rows, cols) if ndim == 2 else flat), rows, ndim


def _update_fast(obj: dict) -> Update | None:
    """The common `update` message (most of a subscriber's input), as _frames_fast; None = use the generic path."""
    if len(obj) != 10:
        return None
    stream, seq, frame, lag, step = obj.get("stream"), obj.get("seq"), obj.get("frame"), obj.get("lag"), obj.get("step")
    incarnation = obj.get("incarnation")
    if type(step) is not int or not 1 <= step <= _MAX_DECIMATION or type(incarnation) is not int \
            or not 1 <= incarnation <= _MAX_INCARNATION:
        return None
    if type(seq) is not int or type(frame) is not int or type(lag) is not int or not 0 <= seq <= _MAX_COUNTER \
            or not 0 <= frame <= _MAX_COUNTER or not 0 <= lag <= _MAX_LAG or not _stream_ok(stream):
        return None
    p = _f8_array(obj.get("p"), _MAX_FRAMES, _MAX_LAG + 1)
    ts = _f8_array(obj.get("ts"), _MAX_FRAMES, 1)
    if p is None or ts is None or ts[2] != 1 or ts[1] != p[1] or (p[2] == 2 and p[0].shape[1] != lag + 1):
        return None
    return Update(stream, incarnation, seq, frame, lag, p[0], ts[0], step)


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


_packer = msgpack.Packer(use_bin_type=True, use_single_float=False, autoreset=True)
_packb = _packer.pack

# The hot-path encoders below write the canonical bytes as a join of pieces: the parts that depend only on the
# stream id (and incarnation) or on the array shapes are packed once and cached (a rig or a stream sends the same
# shapes over and over), the counter is packed per message and the array bytes are copied once. Same bytes as
# packing the map (tests/protocol/test_protocol_codec.py compares them), at a third of the cost for one frame.
_CACHE_MAX = 1024          # entries per piece cache; cleared when full (a peer cycling through shapes or ids)
_frames_heads: dict[str, bytes] = {}
_frames_arrays: dict[tuple, tuple[bytes, bytes]] = {}
_update_heads: dict[tuple, bytes] = {}
_update_arrays: dict[tuple, tuple[bytes, bytes]] = {}


def _bin_header(nbytes: int) -> bytes:
    """msgpack's bin 8/16/32 header, as Packer(use_bin_type=True) writes it for a bytes value of that length."""
    if nbytes < 0x100:
        return b"\xc4" + nbytes.to_bytes(1, "big")
    if nbytes < 0x10000:
        return b"\xc5" + nbytes.to_bytes(2, "big")
    return b"\xc6" + nbytes.to_bytes(4, "big")


def _array_head(name: str, dtype: str, shape: list, nbytes: int) -> bytes:
    """`name: {dtype, shape, data: <bin header>}`: everything of an array field but its data bytes."""
    return (_packb(name) + _packer.pack_map_header(3) + _packb("dtype") + _packb(dtype) + _packb("shape")
            + _packb(shape) + _packb("data") + _bin_header(nbytes))


def _remember(cache: dict, key, value):
    if len(cache) >= _CACHE_MAX:
        cache.clear()
    cache[key] = value
    return value


def encode_update(stream: str, incarnation: int, seq: int, frame: int, lag: int, p: np.ndarray, ts: np.ndarray,
                  step: int = 1) -> bytes:
    """Canonical bytes of an `update` message, equal to encode(Update(...)), for the daemon's hot path.

    The caller guarantees p float64 C-contiguous (n,) or (n, lag+1) and ts float64 (n,)."""
    key = (stream, incarnation)
    head = _update_heads.get(key)
    if head is None:
        head = _remember(_update_heads, key, _packer.pack_map_header(10) + _packb("v") + _packb(_SCHEMA_VERSION)
                         + _packb("type") + _packb("update") + _packb("stream") + _packb(stream)
                         + _packb("incarnation") + _packb(incarnation) + _packb("seq"))
    shape = p.shape
    n = ts.shape[0]
    key = (lag, shape, n)
    arrays = _update_arrays.get(key)
    if arrays is None:
        arrays = _remember(_update_arrays, key, (
            _packb("lag") + _packb(lag) + _array_head("p", "<f8", list(shape), 8 * p.size),
            _array_head("ts", "<f8", [n], 8 * n)))
    return b"".join((head, _packb(seq), b"\xa5frame", _packb(frame), arrays[0], p.tobytes(), arrays[1],
                     ts.tobytes(), b"\xa4step", _packb(step)))


_ack_heads: dict[str, bytes] = {}
_ACK_TAILS = (b"\xa7durable\xc2", b"\xa7durable\xc3")      # durable false / true


def encode_ack(stream: str, counter: int, durable: bool) -> bytes:
    """Canonical bytes of an `ack` message, equal to encode(Ack(...)), for the daemon's hot path (a valid stream
    id and counter: the daemon's own)."""
    head = _ack_heads.get(stream)
    if head is None:
        head = _remember(_ack_heads, stream, _packer.pack_map_header(5) + _packb("v") + _packb(_SCHEMA_VERSION)
                         + _packb("type") + _packb("ack") + _packb("stream") + _packb(stream) + _packb("counter"))
    return head + _packb(counter) + _ACK_TAILS[durable]


def encode_frames(stream: str, counter: int, ts: np.ndarray, x: np.ndarray) -> bytes:
    """Canonical bytes of a `frames` message, equal to encode(Frames(...)), for the rig's hot path.

    The caller (RigPublisher) guarantees the shapes: ts float64 (n,), x float64 or float32 (n, L), C-contiguous,
    little-endian, and a valid stream id; values are not checked here (the daemon checks them).
    """
    head = _frames_heads.get(stream)
    if head is None:
        head = _remember(_frames_heads, stream, _packer.pack_map_header(6) + _packb("v") + _packb(_SCHEMA_VERSION)
                         + _packb("type") + _packb("frames") + _packb("stream") + _packb(stream) + _packb("counter"))
    shape = x.shape
    size = x.itemsize          # 4: float32, 8: float64 (the caller's guarantee)
    key = (shape, size)
    arrays = _frames_arrays.get(key)
    if arrays is None:
        rows, cols = shape
        arrays = _remember(_frames_arrays, key, (
            _array_head("ts", "<f8", [rows], 8 * rows),
            _array_head("x", "<f4" if size == 4 else "<f8", [rows, cols], rows * cols * size)))
    return b"".join((head, _packb(counter), arrays[0], ts.tobytes(), arrays[1], x.tobytes()))
