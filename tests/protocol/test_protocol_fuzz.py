"""Property-based fuzz of the decoder: whatever the bytes, decode returns a message or raises ProtocolError.

Three generators: raw random bytes, random msgpack structures (including maps that look like messages), and
mutations of valid golden vectors (bit flips, truncations, splices), which reach deep into the field checks.
The fast `frames` path must agree with the generic path on every input.
"""
import json

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from actseg.protocol import ALL, INGEST, ProtocolError, decode, encode
from actseg.protocol import codec
from tests.helpers import VECTORS

SEEDS = [(VECTORS / e["file"]).read_bytes() for e in json.loads((VECTORS / "index.json").read_text())["valid"]]
FIELD_NAMES = sorted({f.name for cls in ALL.values() for f in cls.FIELDS} | {"v", "type", "dtype", "shape", "data"})

pytestmark = pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning",
                                        "ignore:invalid value encountered:RuntimeWarning")


def fuzz(n):
    return settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)


def check(data: bytes):
    for allowed in (ALL, INGEST):
        try:
            msg = decode(data, allowed)
        except ProtocolError:
            continue
        # anything accepted re-encodes, and decodes again to the same canonical bytes
        again = encode(msg)
        assert encode(decode(again, allowed)) == again


scalars = st.one_of(st.none(), st.booleans(), st.integers(min_value=-2**63, max_value=2**64 - 1),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=80), st.binary(max_size=80),
                    st.sampled_from(sorted(ALL)), st.sampled_from(["<f8", "<f4", "<i8", ">f8"]))
structures = st.recursive(
    scalars,
    lambda kids: st.one_of(st.lists(kids, max_size=6),
                           st.dictionaries(st.one_of(st.sampled_from(FIELD_NAMES), st.text(max_size=8)), kids,
                                           max_size=8)),
    max_leaves=30)


@fuzz(3000)
@given(st.binary(max_size=512))
def test_random_bytes(data):
    check(data)


@fuzz(400)
@given(structures, st.sampled_from(sorted(ALL)), st.booleans())
def test_random_msgpack_structures(obj, type_name, as_message):
    if as_message and isinstance(obj, dict):
        obj = {"v": 1, "type": type_name, **obj}
    check(msgpack.packb(obj, use_bin_type=True))


@fuzz(1500)
@given(st.sampled_from(SEEDS), st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), max_size=4),
       st.integers(0, 10_000), st.binary(max_size=16))
def test_mutated_vectors(seed, flips, cut, splice):
    data = bytearray(seed)
    for pos, val in flips:
        data[pos % len(data)] = val
    cut %= len(data) + 1
    check(bytes(data[:cut]) + splice + bytes(data[cut:]))


@fuzz(300)
@given(st.integers(1, 5), st.integers(1, 6), st.sampled_from(["<f8", "<f4"]),
       st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=1, max_size=8),
       st.integers(-1, 2**63), st.integers(-1, 7), st.integers(-1, 7))
def test_fast_frames_path_agrees_with_generic(n, cols, dtype, values, counter, ts_rows, x_rows):
    ts_rows, x_rows = (n if ts_rows < 0 else ts_rows), (n if x_rows < 0 else x_rows)
    x = np.resize(np.array(values, dtype=dtype), x_rows * cols)
    obj = {"v": 1, "type": "frames", "stream": "s", "counter": counter,
           "ts": {"dtype": "<f8", "shape": [ts_rows], "data": np.resize(np.array(values[:ts_rows] or [0.0]), ts_rows).tobytes()},
           "x": {"dtype": dtype, "shape": [x_rows, cols], "data": x.tobytes()}}
    fast = codec._frames_fast(obj)
    try:
        generic = codec._decode(msgpack.packb({**obj, "type": "frames"}), {"frames": ALL["frames"], "x": None})
    except ProtocolError:
        assert fast is None
        return
    if fast is not None:
        assert fast.counter == generic.counter
        assert fast.x.tobytes() == generic.x.tobytes() and fast.ts.tobytes() == generic.ts.tobytes()


@fuzz(300)
@given(st.integers(1, 4), st.sampled_from([1, 2]), st.integers(0, 3),
       st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=8),
       st.integers(-1, 2**63), st.integers(-1, 1100), st.integers(-1, 6), st.booleans())
def test_fast_update_path_agrees_with_generic(n, ndim, lag, values, seq, frame_lag, ts_rows, extra_key):
    cols = lag + 1 if ndim == 2 else 1
    ts_rows = n if ts_rows < 0 else ts_rows
    p = np.resize(np.array(values), n * cols)
    obj = {"v": 1, "type": "update", "stream": "s", "seq": seq, "frame": 3, "lag": lag if frame_lag < 0 else frame_lag,
           "p": {"dtype": "<f8", "shape": [n, cols] if ndim == 2 else [n], "data": p.tobytes()},
           "ts": {"dtype": "<f8", "shape": [ts_rows], "data": np.resize(np.array(values), ts_rows).tobytes()}}
    if extra_key:
        obj["zzz"] = 1
    fast = codec._update_fast(obj)
    try:
        generic = codec._decode(msgpack.packb(obj), {"update": ALL["update"], "x": None})
    except ProtocolError:
        assert fast is None
        return
    if fast is not None:
        assert (fast.seq, fast.frame, fast.lag) == (generic.seq, generic.frame, generic.lag)
        assert fast.p.tobytes() == generic.p.tobytes() and fast.ts.tobytes() == generic.ts.tobytes()
        assert fast.p.shape == generic.p.shape
