"""Answers to peers on a ROUTER socket (ingest or control): never blocking, best effort, errors counted."""
from __future__ import annotations

import zmq

from actseg.protocol import ErrorCode, ErrorMessage, encode


class Replier:
    """Sends replies and `error` messages; a peer that is gone or whose queue is full loses its reply (counted),
    the daemon never waits for it."""

    def __init__(self, metrics):
        self.metrics = metrics
        self.errors_sent = 0

    def reply(self, raw: zmq.Socket, envelope: list, msg) -> None:
        try:
            raw.send_multipart([*envelope, encode(msg, validate=False)], flags=zmq.NOBLOCK)
        except (zmq.Again, zmq.ZMQError):
            self.metrics.frames_dropped.labels("reply_undeliverable").inc()

    def send_encoded(self, raw: zmq.Socket, envelope: list, data: bytes) -> None:
        try:
            raw.send_multipart([*envelope, data], flags=zmq.NOBLOCK)
        except (zmq.Again, zmq.ZMQError):
            self.metrics.frames_dropped.labels("reply_undeliverable").inc()

    def error(self, raw, envelope, code: ErrorCode, message: str, ref_type=None, stream=None, counter=None) -> None:
        self.errors_sent += 1
        self.metrics.errors_sent.labels(ErrorCode(code).name).inc()
        self.reply(raw, envelope, ErrorMessage(int(code), message[:1024], ref_type, stream, counter))
