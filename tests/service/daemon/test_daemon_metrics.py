"""The daemon's metrics: plain tallies exposed in Prometheus text format at scrape time."""
from prometheus_client import generate_latest
from prometheus_client.parser import text_string_to_metric_families

from actseg.service.daemon.metrics import Metrics


def samples(m: Metrics) -> dict:
    out = {}
    for family in text_string_to_metric_families(generate_latest(m.registry).decode()):
        for s in family.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def test_counters_and_labelled_children_are_exposed_with_their_values():
    m = Metrics()
    m.frames_in.inc(3)
    m.frames_in.inc()
    m.frames_dropped.labels("late").inc(2)
    m.frames_dropped.labels("late").inc(5)
    m.frames_dropped.labels("duplicate").inc()
    got = samples(m)
    assert got[("actseg_frames_in_total", ())] == 4.0
    assert got[("actseg_frames_dropped_total", (("reason", "late"),))] == 7.0
    assert got[("actseg_frames_dropped_total", (("reason", "duplicate"),))] == 1.0
    assert m.frames_dropped.labels("late") is m.frames_dropped.labels("late")


def test_histogram_buckets_are_cumulative_and_inclusive_of_their_bound():
    m = Metrics()
    for v in (25e-6, 30e-6, 2e-3, 5.0):       # 25e-6 lies on a bound: it counts in that bucket (le = <=)
        m.publish_latency.observe(v)
    got = samples(m)
    bucket = lambda le: got[("actseg_publish_latency_seconds_bucket", (("le", le),))]
    assert bucket("2.5e-05") == 1 and bucket("5e-05") == 2 and bucket("0.001") == 2
    assert bucket("0.0025") == 3 and bucket("1.0") == 3 and bucket("+Inf") == 4
    assert got[("actseg_publish_latency_seconds_count", ())] == 4
    assert abs(got[("actseg_publish_latency_seconds_sum", ())] - (25e-6 + 30e-6 + 2e-3 + 5.0)) < 1e-12


def test_wrong_label_count_is_refused():
    import pytest
    with pytest.raises(ValueError, match="takes labels"):
        Metrics().disconnects.labels("ingest")
