#!/usr/bin/env python3
"""Regenerate the golden vectors of protocol v1: `python protocol/vectors/make_vectors.py [OUT_DIR]`.

Writes one <name>.msgpack per message (canonical encoding) and index.json describing each: the decoded content
(actseg.protocol.describe), the byte length and SHA-256. `invalid` entries are byte strings every conforming
decoder must refuse, with the error code it must report. tests/protocol/test_protocol_vectors.py checks that the
committed files equal this script's output and that decode -> encode reproduces every byte.
"""
from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import msgpack
import numpy as np

from actseg.protocol import (Ack, Boundary, Close, Closed, CloseStreamRequest, DaemonHeartbeat, ErrorCode, ErrorMessage, Frames, Heartbeat,
                             ListStreamsRequest, Open, Opened, SnapshotReply, SnapshotRequest, StatusReply,
                             StatusRequest, StreamClosed, StreamOpened, StreamProfile, StreamsReply, Update,
                             encode, to_wire)
from actseg.protocol.describe import describe

NAN = float("nan")
# a stream's incarnation (protocol/incarnation.py): opened at 1718000000.000 s since the Unix epoch, random bits 677
INC = (1718000000000 << 11) | 677


def valid_messages():
    ch = ["lelbow_rx", "lelbow_ry", "rshoulder_rz"]
    ramp = np.arange(6, dtype=np.float64).reshape(2, 3) / 8.0
    yield "open_minimal", Open("rig-1", dims=3, dt=1 / 120)
    yield "open_full", Open("rig-1", dims=3, dt=1 / 120, channels=ch, order=4,
                            noise_sd=np.array([0.05, 0.1, 0.025]), coef_var=100.0, nu=5.5, hazard=0.01,
                            lag=12, max_hypotheses=0, all_lags=True, first_counter=1000, decimation=1,
                            calibrate=False)
    yield "open_decimated", Open("rig-1", dims=3, dt=1 / 120, channels=ch, granularity="activities", decimation=4,
                                 calibrate=True)
    yield "frames_one", Frames("rig-1", 0, np.array([0.0]), np.array([[0.5, -0.25, 1.0]]))
    yield "frames_batch_f8", Frames("rig-1", 1, np.array([1 / 120, 2 / 120]), ramp)
    yield "frames_batch_f4_missing", Frames("rig-1", 3, np.array([0.025, 0.03333]),
                                            np.array([[0.5, NAN, 0.125], [NAN, NAN, NAN]], dtype=np.float32))
    yield "close", Close("rig-1")
    yield "heartbeat_stream", Heartbeat("rig-1", 1718000000.25)
    yield "heartbeat_bare", Heartbeat()
    yield "opened", Opened("rig-1", INC, resumed=False, next_counter=0, seq=0, durable=False)
    yield "opened_resumed", Opened("rig-1", INC, resumed=True, next_counter=4812, seq=9931, durable=True)
    yield "error_frames", ErrorMessage(int(ErrorCode.DIMS_MISMATCH), "frames have 4 values per row, stream has 3",
                                       "frames", "rig-1", 17)
    yield "error_undecodable", ErrorMessage(int(ErrorCode.MALFORMED), "not a msgpack message (ValueError)")
    yield "ack", Ack("rig-1", 2, False)
    yield "closed", Closed("rig-1", 240, 240)
    yield "stream_opened", StreamOpened("rig-1", INC, 0, dims=3, dt=1 / 120, channels=ch, order=3, noise_sd=0.05,
                                        coef_var=160.0, nu=None, hazard=1 / 120, lag=30, max_hypotheses=256,
                                        decimation=1, calibrate=False)
    yield "stream_opened_self_calibrating", StreamOpened(
        "rig-1", INC, 0, dims=3, dt=1 / 120, channels=ch, order=3, noise_sd=0.0032, coef_var=1.5e5, nu=None,
        hazard=1 / 30, lag=45, max_hypotheses=192, granularity="movements", decimation=4, calibrate=True)
    yield "stream_profile_preset", StreamProfile("rig-1", INC, 1, 0, 0, "preset", "movements", 3, 0.0032, 1.5e5,
                                                 None, 1 / 30)
    yield "stream_profile_calibrated", StreamProfile(
        "rig-1", INC, 87, 1, 1560, "calibrated", "movements", 3, np.array([0.0031, 0.0029, 0.0042]), 1.25e5,
        None, 1 / 30, 10.0, "calibrated on 10.0 s of this stream")
    yield "stream_profile_failed", StreamProfile(
        "rig-1", INC, 88, 2, 3960, "failed", "movements", 3, np.array([0.0031, 0.0029, 0.0042]), 1.25e5, None,
        1 / 30, 60.0, "cannot calibrate: channel rshoulder_rz constant over the window")
    yield "update_decimated", Update("rig-1", INC, 5, 1200, 45, np.array([0.125, 0.5]),
                                     np.array([10.025, 10.05833]), 4)
    yield "update_one", Update("rig-1", INC, 1, 0, 30, np.array([0.0]), np.array([0.0]))
    yield "update_batch_missing_ts", Update("rig-1", INC, 2, 1, 30, np.array([0.125, 0.5]),
                                            np.array([1 / 120, NAN]))
    yield "update_all_lags", Update("rig-1", INC, 3, 3, 2, np.array([[1.0, 0.0, 0.0], [0.25, 0.5, 0.0]]),
                                    np.array([0.025, 0.03333]))
    yield "boundary", Boundary("rig-1", INC, 4, "rig-1:96", 96, 0.8, 0.875, 0)
    yield "boundary_revised", Boundary("rig-1", INC, 7, "rig-1:3", 97, 0.8083333333333333, 0.4375, 2, True,
                                       False)
    yield "stream_closed", StreamClosed("rig-1", INC, 5, 240, "close")
    yield "daemon_heartbeat", DaemonHeartbeat(1718000000.5, 12.25, 3)
    yield "status", StatusRequest()
    yield "list_streams", ListStreamsRequest()
    yield "snapshot", SnapshotRequest("rig-1")
    yield "close_stream", CloseStreamRequest("rig-1")
    yield "status_reply", StatusReply("actseg 0.1.0 protocol 1", 12.5, 1, 240, 0, False, 2 * 2**20, 2**30, 0)
    yield "streams_reply", StreamsReply([{"stream": "rig-1", "incarnation": INC, "dims": 3, "lag": 30,
                                          "frames": 240, "seq": 5, "next_counter": 240}])
    yield "snapshot_reply", SnapshotReply("rig-1", INC, 5, 3, 1 / 120, 2, 239, np.array([0.0625, 0.125, 0.25]),
                                          [{"id": "rig-1:96", "seq": 4, "frame": 96, "time": 0.8, "p": 0.875,
                                            "revision": 0, "final": True, "confirmed": True}], 240)
    yield "snapshot_reply_decimated", SnapshotReply("rig-1", INC, 5, 3, 1 / 120, 2, 236,
                                                    np.array([0.0625, 0.125, 0.25]), [], 240, 4)
    yield "snapshot_reply_empty", SnapshotReply("rig-1", INC, 0, 3, 1 / 120, 2)


def _pack(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _arr(dtype, shape, values) -> dict:
    return {"dtype": dtype, "shape": shape, "data": np.asarray(values, dtype=dtype).tobytes()}


def invalid_messages():
    frames_ok = {"v": 1, "type": "frames", "stream": "rig-1", "counter": 0,
                 "ts": _arr("<f8", [1], [0.0]), "x": _arr("<f8", [1, 3], [[0.0, 1.0, 2.0]])}
    good = encode(Frames("rig-1", 0, np.array([0.0]), np.array([[0.0, 1.0, 2.0]])))
    yield "empty", b"", ErrorCode.MALFORMED
    yield "truncated", good[:-5], ErrorCode.MALFORMED
    yield "trailing_bytes", good + b"\x00", ErrorCode.MALFORMED
    yield "never_used_byte", b"\xc1", ErrorCode.MALFORMED
    yield "not_a_map", _pack([1, "frames"]), ErrorCode.NOT_A_MAP
    yield "version_2", _pack({**frames_ok, "v": 2}), ErrorCode.UNSUPPORTED_VERSION
    yield "no_version", _pack({k: v for k, v in frames_ok.items() if k != "v"}), ErrorCode.UNSUPPORTED_VERSION
    yield "unknown_type", _pack({"v": 1, "type": "launch"}), ErrorCode.UNKNOWN_TYPE
    yield "missing_counter", _pack({k: v for k, v in frames_ok.items() if k != "counter"}), ErrorCode.MISSING_FIELD
    yield "unknown_field", _pack({**frames_ok, "extra": 1}), ErrorCode.UNKNOWN_FIELD
    yield "counter_is_string", _pack({**frames_ok, "counter": "0"}), ErrorCode.WRONG_TYPE
    yield "counter_is_bool", _pack({**frames_ok, "counter": True}), ErrorCode.WRONG_TYPE
    yield "counter_negative", _pack({**frames_ok, "counter": -1}), ErrorCode.OUT_OF_RANGE
    yield "stream_bad_charset", _pack({**frames_ok, "stream": "rig 1"}), ErrorCode.OUT_OF_RANGE
    yield "stream_too_long", _pack({**frames_ok, "stream": "r" * 65}), ErrorCode.LIMIT_EXCEEDED
    yield "x_bytes_short", _pack({**frames_ok, "x": {**frames_ok["x"], "data": b"\x00" * 16}}), ErrorCode.BAD_ARRAY
    yield "x_dtype_int", _pack({**frames_ok, "x": _arr("<i8", [1, 3], [[0, 1, 2]])}), ErrorCode.BAD_ARRAY
    yield "x_big_endian", _pack({**frames_ok, "x": _arr(">f8", [1, 3], [[0, 1, 2]])}), ErrorCode.BAD_ARRAY
    yield "x_infinite", _pack({**frames_ok, "x": _arr("<f8", [1, 3], [[0, np.inf, 2]])}), ErrorCode.BAD_VALUE
    yield "ts_nan", _pack({**frames_ok, "ts": _arr("<f8", [1], [np.nan])}), ErrorCode.BAD_VALUE
    yield "ts_count_mismatch", _pack({**frames_ok, "ts": _arr("<f8", [2], [0.0, 0.1])}), ErrorCode.BAD_ARRAY
    yield "open_dims_513", _pack({"v": 1, "type": "open", "stream": "rig-1", "dims": 513, "dt": 0.01}), \
        ErrorCode.OUT_OF_RANGE
    yield "open_hazard_1", _pack({"v": 1, "type": "open", "stream": "rig-1", "dims": 3, "dt": 0.01,
                                  "hazard": 1.0}), ErrorCode.OUT_OF_RANGE
    yield "open_channels_count", _pack({"v": 1, "type": "open", "stream": "rig-1", "dims": 3, "dt": 0.01,
                                        "channels": ["a", "b"]}), ErrorCode.BAD_ARRAY
    yield "ext_type", _pack({"v": 1, "type": "close", "stream": msgpack.ExtType(5, b"x")}), ErrorCode.WRONG_TYPE
    update_ok = to_wire(Update("rig-1", INC, 1, 0, 30, np.array([0.0]), np.array([0.0])))
    yield "update_no_incarnation", _pack({k: v for k, v in update_ok.items() if k != "incarnation"}), \
        ErrorCode.MISSING_FIELD
    yield "update_incarnation_0", _pack({**update_ok, "incarnation": 0}), ErrorCode.OUT_OF_RANGE
    yield "stream_closed_incarnation_2_53", _pack({"v": 1, "type": "stream_closed", "stream": "rig-1",
                                                   "incarnation": 2**53, "seq": 5, "frames": 240,
                                                   "reason": "close"}), ErrorCode.OUT_OF_RANGE
    yield "invalid_utf8", b"\x83\xa1v\x01\xa4type\xa5close\xa6stream\xa2\xff\xfe", ErrorCode.WRONG_TYPE


def build(out_dir: Path) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    index = {"schema_version": 1, "about": "golden vectors of the actseg wire protocol; see protocol/SPEC.md",
             "valid": [], "invalid": []}
    for name, msg in valid_messages():
        data = encode(msg)
        (out_dir / f"{name}.msgpack").write_bytes(data)
        index["valid"].append({"file": f"{name}.msgpack", "type": msg.TYPE, "bytes": len(data),
                               "sha256": hashlib.sha256(data).hexdigest(), "decoded": describe(msg)})
    for name, data, code in invalid_messages():
        (out_dir / f"invalid_{name}.msgpack").write_bytes(data)
        index["invalid"].append({"file": f"invalid_{name}.msgpack", "bytes": len(data),
                                 "sha256": hashlib.sha256(data).hexdigest(), "error_code": int(code),
                                 "error_name": code.name})
    (out_dir / "index.json").write_text(json.dumps(index, indent=1) + "\n")
    return index


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent
    idx = build(target)
    print(f"wrote {len(idx['valid'])} valid and {len(idx['invalid'])} invalid vectors to {target}")
