"""Shard sets: the rendezvous rule of SPEC.md "Shards" (golden weights for other implementations), its minimal
movement when a set grows or shrinks, its balance, and the text form."""
from __future__ import annotations

import doctest

import pytest
from hypothesis import given, settings, strategies as st

from actseg.protocol import shards
from actseg.protocol.shards import MAX_SHARDS, Shard, ShardSet, ShardSetError, shard_for, weight

# (stream, weights of shards 0, 1, 2): the values SPEC.md lists, for checking an implementation in another language.
GOLDEN = [
    ("rig-1", (10977637053642562307, 9551294882754655651, 11326776249941636171)),
    ("rig-2", (10341390304966744052, 17371593771676514618, 11643223480254512726)),
    ("αβ", (14292002824726980115, 3755955777934352887, 17415501375486557390)),
]


@pytest.mark.parametrize("stream,weights", GOLDEN)
def test_golden_weights(stream, weights):
    assert tuple(weight(i, stream) for i in range(3)) == weights
    assert shard_for(stream, 3) == max(range(3), key=lambda i: weights[i])


def test_golden_choices():
    assert [shard_for("rig-1", n) for n in (1, 2, 3, 4, 8)] == [0, 0, 2, 2, 5]
    assert [shard_for("rig-2", n) for n in (1, 2, 3, 4, 8)] == [0, 1, 1, 1, 4]


@settings(max_examples=300, deadline=None)
@given(stream=st.text(min_size=1, max_size=40), n=st.integers(1, 40))
def test_growing_moves_a_stream_only_to_the_new_shard(stream, n):
    before, after = shard_for(stream, n), shard_for(stream, n + 1)
    assert after in (before, n)


def test_growing_moves_about_one_in_n_plus_one():
    ids = [f"rig-{k}" for k in range(20000)]
    moved = sum(shard_for(s, 4) != shard_for(s, 5) for s in ids)
    assert abs(moved / len(ids) - 1 / 5) < 0.015
    # dropping the last shard moves exactly its own streams
    assert all(shard_for(s, 4) == shard_for(s, 5) for s in ids if shard_for(s, 5) != 4)


def test_balance():
    counts = [0] * 8
    for k in range(40000):
        counts[shard_for(f"vicon/{k}", 8)] += 1
    assert max(counts) / min(counts) < 1.08, counts


def test_parse_implied_ports_and_ranges():
    s = ShardSet.parse(" tcp://actseg-{0..2}.actseg.lab.svc:5555 , tcp://10.0.0.9:6000")
    assert len(s) == 4
    assert s[1] == Shard("tcp://actseg-1.actseg.lab.svc:5555", "tcp://actseg-1.actseg.lab.svc:5556",
                         "tcp://actseg-1.actseg.lab.svc:5557")
    assert s[3].control == "tcp://10.0.0.9:6002"
    explicit = ShardSet.parse("ipc:///run/a/in|ipc:///run/a/pub|ipc:///run/a/ctl")
    assert explicit[0].publish == "ipc:///run/a/pub"
    for text in ("tcp://127.0.0.1:5555,tcp://127.0.0.1:5565",
                 "ipc:///run/a/in|ipc:///run/a/pub|ipc:///run/a/ctl,tcp://h:7000"):
        assert ShardSet.parse(text).to_text() == text


def test_on_one_host_is_the_serve_layout():
    s = ShardSet.on_one_host(3, base_port=7000)
    assert [sh.ingest for sh in s] == ["tcp://127.0.0.1:7000", "tcp://127.0.0.1:7010", "tcp://127.0.0.1:7020"]
    assert s[2].control == "tcp://127.0.0.1:7022"


@pytest.mark.parametrize("text,says", [
    ("", "empty"), ("tcp://a:5555,,tcp://b:5555", "empty"),
    ("tcp://a", "tcp://HOST:PORT"), ("udp://a:5", "tcp://HOST:PORT"), ("tcp://a:65535", "PORT"),
    ("a|b", "INGEST|PUBLISH|CONTROL"), ("tcp://a:1|tcp://a:2|http://a:3", "tcp:// or ipc://"),
    ("tcp://a-{3..1}:5555", "count up"), ("tcp://a-{0..9999}:5555", "at most"),
    ("tcp://a-{0..1}-{0..1}:5555", "one {A..B}"), ("tcp://a:5555,tcp://a:5555", "twice"),
    ("tcp://a:5555,tcp://a:5556", "twice"),
])
def test_bad_shard_sets_say_why(text, says):
    with pytest.raises(ShardSetError, match=says.replace("|", r"\|").replace("{", r"\{")):
        ShardSet.parse(text)


def test_counts_are_bounded():
    with pytest.raises(ShardSetError):
        shard_for("x", 0)
    with pytest.raises(ShardSetError):
        shard_for("x", MAX_SHARDS + 1)


def test_module_example():
    assert doctest.testmod(shards).failed == 0
    assert doctest.testmod(shards).attempted >= 2
