"""Prometheus metrics of one daemon (its own registry, so several daemons can live in one test process).

Served as text on http://METRICS_BIND:METRICS_PORT/metrics by prometheus_client's HTTP server thread.
"""
from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, start_http_server

# Publish latency is sub-millisecond when healthy; the buckets resolve 25 us .. 1 s.
LATENCY_BUCKETS = (25e-6, 50e-6, 100e-6, 250e-6, 500e-6, 1e-3, 2.5e-3, 5e-3, 10e-3, 25e-3, 50e-3, 100e-3,
                   250e-3, 1.0)


class Metrics:
    def __init__(self):
        r = self.registry = CollectorRegistry()
        self.frames_in = Counter("actseg_frames_in", "Frames accepted into a stream's engine", registry=r)
        self.frames_dropped = Counter("actseg_frames_dropped", "Frames received but not used, by reason",
                                      ["reason"], registry=r)
        self.missing_frames = Counter("actseg_missing_frames",
                                      "Frames the engine saw as missing (counter gaps and NaN rows)", registry=r)
        self.partial_frames = Counter("actseg_partial_frames",
                                      "Received frames with some but not all values NaN (treated as missing)",
                                      registry=r)
        self.sequence_gaps = Counter("actseg_sequence_gaps", "Frame-counter jumps in incoming streams", registry=r)
        self.decode_errors = Counter("actseg_decode_errors", "Incoming messages refused by the protocol decoder",
                                     ["code"], registry=r)
        self.errors_sent = Counter("actseg_errors_sent", "Error replies sent to rigs and control clients",
                                   ["code"], registry=r)
        self.messages_in = Counter("actseg_messages_in", "Decoded incoming messages by type", ["type"], registry=r)
        self.bytes_in = Counter("actseg_bytes_in", "Bytes of incoming ingest messages", registry=r)
        self.published = Counter("actseg_published_messages", "Messages published to subscribers by type",
                                 ["type"], registry=r)
        self.streams_active = Gauge("actseg_streams_active", "Open streams", registry=r)
        self.streams_opened = Counter("actseg_streams_opened", "Streams opened (or resumed)", registry=r)
        self.streams_closed = Counter("actseg_streams_closed", "Streams closed, by reason", ["reason"], registry=r)
        self.publish_latency = Histogram("actseg_publish_latency_seconds",
                                         "From receiving a frames message to publishing its update",
                                         buckets=LATENCY_BUCKETS, registry=r)
        self.engine_seconds = Counter("actseg_engine_seconds", "Time spent in the engine", registry=r)
        self.ingest_connections = Counter("actseg_ingest_connection_events",
                                          "Ingest socket connection events (a peer that sends more than "
                                          "max_message_bytes is disconnected by libzmq)", ["event"], registry=r)
        self.disconnects = Counter("actseg_disconnects", "Connections that ended, by socket and cause (too_large: "
                                   "cut off by libzmq at max_message_bytes; auth_failed: Curve key not allowed; "
                                   "see service/daemon/monitor.py)", ["socket", "cause"], registry=r)
        self.checkpoints = Counter("actseg_checkpoints", "Stream checkpoints written", registry=r)
        self.checkpoint_failures = Counter("actseg_checkpoint_failures", "Stream checkpoints that failed", registry=r)
        self.checkpoint_seconds = Histogram("actseg_checkpoint_seconds", "From state copy to durable file",
                                            buckets=(1e-3, 2.5e-3, 5e-3, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0),
                                            registry=r)
        self.loop_lag = Gauge("actseg_event_loop_lag_seconds", "Last measured event-loop scheduling delay",
                              registry=r)
        self._server = None
        self._children: dict = {}

    def _child(self, metric, label: str):
        key = (id(metric), label)
        child = self._children.get(key)
        if child is None:   # labels() costs a lock and a dict lookup per call; the hot path caches children
            child = self._children[key] = metric.labels(label)
        return child

    def published_by_type(self, kind: str):
        return self._child(self.published, kind)

    def messages_in_by_type(self, kind: str):
        return self._child(self.messages_in, kind)

    def serve(self, bind: str, port: int):
        """Start the HTTP endpoint; returns the bound port (useful with port 0 in tests)."""
        server, _thread = start_http_server(port, addr=bind, registry=self.registry)
        self._server = server
        return server.server_address[1]

    def close(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
