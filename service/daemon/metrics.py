"""Prometheus metrics of one daemon (its own registry, so several daemons can live in one test process).

Served as text on http://METRICS_BIND:METRICS_PORT/metrics by prometheus_client's HTTP server thread.

Counters and histograms are plain numbers that the event-loop thread bumps (`Tally`, `TallyHistogram`) and a
collector reads at scrape time: prometheus_client's own Counter.inc takes a lock and costs about a microsecond,
and the daemon bumps a dozen of them per message. Only the event-loop thread writes them; the scrape thread
reads numbers, so a scrape may see one message's counters half-updated, never a torn value.
"""
from __future__ import annotations

from bisect import bisect_left

from prometheus_client import CollectorRegistry, Gauge, start_http_server
from prometheus_client.core import CounterMetricFamily, HistogramMetricFamily

# Publish latency is sub-millisecond when healthy; the buckets resolve 25 us .. 1 s.
LATENCY_BUCKETS = (25e-6, 50e-6, 100e-6, 250e-6, 500e-6, 1e-3, 2.5e-3, 5e-3, 10e-3, 25e-3, 50e-3, 100e-3,
                   250e-3, 1.0)


class Tally:
    """A counter (optionally labelled: `labels(...)` returns the child for those label values)."""
    __slots__ = ("name", "doc", "labelnames", "value", "children")

    def __init__(self, name: str, doc: str, labelnames=(), registry=None):
        self.name, self.doc, self.labelnames = name, doc, tuple(labelnames)
        self.value = 0.0
        self.children: dict = {}
        if registry is not None:
            registry.register(self)     # a collector: the registry calls collect() at scrape time

    def inc(self, amount: float = 1.0) -> None:
        self.value += amount

    def labels(self, *values) -> "Tally":
        child = self.children.get(values)
        if child is None:
            if len(values) != len(self.labelnames):
                raise ValueError(f"{self.name} takes labels {self.labelnames}, got {values}")
            child = self.children[values] = Tally(self.name, self.doc)
        return child

    def collect(self):
        family = CounterMetricFamily(self.name, self.doc, labels=self.labelnames or None)
        if self.labelnames:
            for values, child in list(self.children.items()):
                family.add_metric(list(values), child.value)
        else:
            family.add_metric([], self.value)
        yield family


class TallyHistogram:
    """A histogram with fixed bucket upper bounds (le); counts per bucket, exposed cumulative."""
    __slots__ = ("name", "doc", "bounds", "counts", "sum")

    def __init__(self, name: str, doc: str, buckets, registry=None):
        self.name, self.doc, self.bounds = name, doc, tuple(float(b) for b in buckets)
        self.counts = [0] * (len(self.bounds) + 1)      # the last one: above every bound (+Inf)
        self.sum = 0.0
        if registry is not None:
            registry.register(self)

    def observe(self, value: float) -> None:
        self.counts[bisect_left(self.bounds, value)] += 1
        self.sum += value

    def collect(self):
        counts, running, buckets = list(self.counts), 0, []
        for bound, c in zip((*self.bounds, float("inf")), counts):
            running += c
            buckets.append(("+Inf" if bound == float("inf") else repr(bound), running))
        family = HistogramMetricFamily(self.name, self.doc)
        family.add_metric([], buckets, self.sum)
        yield family


#: The pipeline's stages (service/daemon/pipeline.py), timed per batch of messages, not per message.
STAGES = ("recv", "decode", "admit", "engine", "events", "encode", "publish", "ack")


class StageClock:
    """actseg_stage_seconds_total{stage} and actseg_stage_messages_total{stage}: the time the pipeline spends
    in each stage and the messages that went through it. The pipeline reads time.perf_counter_ns() around a
    stage of a whole batch and adds the span and the batch's message count here, with the label children
    looked up once: a few calls per batch, nothing per message."""
    __slots__ = ("seconds", "messages")

    def __init__(self, seconds: Tally, messages: Tally):
        self.seconds = {stage: seconds.labels(stage) for stage in STAGES}
        self.messages = {stage: messages.labels(stage) for stage in STAGES}

    def add(self, stage: str, nanoseconds: int, messages: int) -> None:
        self.seconds[stage].value += nanoseconds * 1e-9
        self.messages[stage].value += messages


class Metrics:
    def __init__(self):
        r = self.registry = CollectorRegistry()
        self.frames_in = Tally("actseg_frames_in", "Frames accepted into a stream's engine", registry=r)
        self.frames_dropped = Tally("actseg_frames_dropped", "Frames received but not used, by reason",
                                    ["reason"], registry=r)
        self.missing_frames = Tally("actseg_missing_frames",
                                    "Frames the engine saw as missing (counter gaps and NaN rows)", registry=r)
        self.partial_frames = Tally("actseg_partial_frames",
                                    "Received frames with some but not all values NaN (treated as missing)",
                                    registry=r)
        self.sequence_gaps = Tally("actseg_sequence_gaps", "Frame-counter jumps in incoming streams", registry=r)
        self.decode_errors = Tally("actseg_decode_errors", "Incoming messages refused by the protocol decoder",
                                   ["code"], registry=r)
        self.errors_sent = Tally("actseg_errors_sent", "Error replies sent to rigs and control clients",
                                 ["code"], registry=r)
        self.messages_in = Tally("actseg_messages_in", "Decoded incoming messages by type", ["type"], registry=r)
        self.bytes_in = Tally("actseg_bytes_in", "Bytes of incoming ingest messages", registry=r)
        self.published = Tally("actseg_published_messages", "Messages published to subscribers by type",
                               ["type"], registry=r)
        self.streams_active = Gauge("actseg_streams_active", "Open streams", registry=r)
        self.streams_opened = Tally("actseg_streams_opened", "Streams opened (or resumed)", registry=r)
        self.streams_closed = Tally("actseg_streams_closed", "Streams closed, by reason", ["reason"], registry=r)
        self.publish_latency = TallyHistogram("actseg_publish_latency_seconds",
                                              "From receiving a frames message to publishing its update",
                                              buckets=LATENCY_BUCKETS, registry=r)
        self.engine_seconds = Tally("actseg_engine_seconds",
                                    "Seconds the engine threads spent running streams' frames (summed over them)",
                                    registry=r)
        self.engine_threads = Gauge("actseg_engine_threads", "Threads the streams' engines run on ([engine] workers)",
                                    registry=r)
        self.ingest_batch = TallyHistogram("actseg_ingest_batch_messages",
                                           "Messages taken per batch by the pipeline: batches grow when the daemon "
                                           "falls behind (one message per batch when it keeps up)",
                                           buckets=(1, 2, 4, 8, 16, 32, 64), registry=r)
        self.ingest_connections = Tally("actseg_ingest_connection_events",
                                        "Ingest socket connection events (a peer that sends more than "
                                        "max_message_bytes is disconnected by libzmq)", ["event"], registry=r)
        self.disconnects = Tally("actseg_disconnects", "Connections that ended, by socket and cause (too_large: "
                                 "cut off by libzmq at max_message_bytes; auth_failed: Curve key not allowed; "
                                 "see service/daemon/monitor.py)", ["socket", "cause"], registry=r)
        self.checkpoints = Tally("actseg_checkpoints", "Stream checkpoints written", registry=r)
        self.checkpoint_failures = Tally("actseg_checkpoint_failures", "Stream checkpoints that failed", registry=r)
        self.checkpoints_refused = Tally("actseg_checkpoints_refused", "Checkpoints not restored at start-up: "
                                         "another stream's, rolled back, or missing (the stream cannot resume)",
                                         registry=r)
        self.disk_errors = Tally("actseg_disk_errors", "Checkpoint and recording writes the disk refused, by what "
                                 "and errno (ENOSPC, EFBIG, EROFS, EMFILE, EIO, ...): the daemon goes on",
                                 ["what", "errno"], registry=r)
        self.recordings_deleted = Tally("actseg_recordings_deleted", "Finished recordings deleted by the "
                                        "[recording] quota", registry=r)
        self.checkpoint_seconds = TallyHistogram("actseg_checkpoint_seconds", "From state copy to durable file",
                                                 buckets=(1e-3, 2.5e-3, 5e-3, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0),
                                                 registry=r)
        self.calibrations = Tally("actseg_calibrations", "Self-calibrations of streams, by what became of them "
                                  "(started, calibrated, failed, timed_out)", ["status"], registry=r)
        self.engine_bytes = Gauge("actseg_engine_bytes", "Engine memory the open streams hold (their settings' "
                                  "engine_bytes, summed)", registry=r)
        self.engine_budget = Gauge("actseg_engine_budget_bytes", "The daemon-wide engine-memory budget ([limits] "
                                   "max_engine_bytes, or half the memory the daemon may use)", registry=r)
        self.left_on_disk = Gauge("actseg_streams_left_on_disk", "Checkpointed streams not restored for want of "
                                  "engine memory (their checkpoints stay; they resume once there is room)", registry=r)
        self.refused = Tally("actseg_admission_refused", "Requests refused by admission, by reason (memory_budget, "
                             "peer_streams, peer_memory, control_rate, descriptors)", ["reason"], registry=r)
        self.connections_shed = Tally("actseg_connections_shed", "Connections closed at once because the daemon "
                                      "holds [limits] max_connections already (half-open floods)", ["socket"],
                                      registry=r)
        self.loop_lag = Gauge("actseg_event_loop_lag_seconds", "Last measured event-loop scheduling delay",
                              registry=r)
        self.stage_seconds = Tally("actseg_stage_seconds", "Seconds the pipeline spent per stage (recv, decode, "
                                   "admit, engine, events, encode, publish, ack), timed per batch", ["stage"],
                                   registry=r)
        self.stage_messages = Tally("actseg_stage_messages", "Messages through each pipeline stage (recv and decode: "
                                    "ingest messages; admit: frames messages admitted; engine and events: those "
                                    "that completed analysis frames; encode and publish: published messages; "
                                    "ack: acks sent)", ["stage"], registry=r)
        self.stages = StageClock(self.stage_seconds, self.stage_messages)
        self._server = None

    def published_by_type(self, kind: str) -> Tally:
        return self.published.labels(kind)

    def messages_in_by_type(self, kind: str) -> Tally:
        return self.messages_in.labels(kind)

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
