"""The shard rules of the client without daemons: which shards can hold a stream, what a look-up decides, which
strings are shard sets, and how --shards and ACTSEG_SHARDS combine with a command's endpoint flags."""
import argparse

import pytest

from actseg.client.cli.shard_options import ENV, ShardOptionError, add_shards_option, shards_from_args
from actseg.client.errors import DaemonTimeout, ShardConflict, ShardUnavailable
from actseg.client.shard_target import is_shard_set_text, shard_set_or_none
from actseg.client.sharded_control import Location
from actseg.protocol import ErrorCode
from actseg.protocol.shards import ShardSet, ShardSetError, candidate_shards, shard_for

NAMES = [f"rig-{i}" for i in range(300)]


def test_a_set_that_did_not_grow_has_one_candidate_per_stream_its_hash():
    for name in NAMES:
        assert candidate_shards(name, 4) == [shard_for(name, 4)]
        assert ShardSet.parse("tcp://h:5555,tcp://h:5565,tcp://h:5575,tcp://h:5585").candidates(name) == \
            [shard_for(name, 4)]


def test_a_grown_set_adds_the_hash_of_every_size_since_it_grew():
    # the SPEC's table: rig-1 is on shard 0, 0, 2, 2 of sets of 1..4 shards; rig-2 on 0, 1, 1, 1
    assert candidate_shards("rig-1", 4, grown_from=1) == [0, 2] and candidate_shards("rig-2", 4, 1) == [0, 1]
    assert candidate_shards("rig-1", 4, grown_from=2) == [0, 2] and candidate_shards("rig-2", 4, 2) == [1]
    assert candidate_shards("rig-1", 4, grown_from=3) == [2]
    for name in NAMES:
        c = candidate_shards(name, 4, grown_from=1)
        assert c[0] == 0 and shard_for(name, 4) in c and c == sorted(set(c))
        # growing a set adds at most the new hash: the old candidates stay candidates
        assert set(candidate_shards(name, 3, 1)) <= set(c) <= set(candidate_shards(name, 3, 1)) | {shard_for(name, 4)}
        assert candidate_shards(name, 4, 3) == sorted({shard_for(name, 3), shard_for(name, 4)})
    # the last shard of four is a candidate only for the streams that hash to it
    assert sum(3 in candidate_shards(n, 4, 1) for n in NAMES) == sum(shard_for(n, 4) == 3 for n in NAMES)


def test_grown_from_is_part_of_the_text_form_and_checked():
    text = "tcp://h:5555,tcp://h:5565,tcp://h:5575;grown_from=2"
    grown = ShardSet.parse(text)
    assert grown.grown_from == 2 and len(grown) == 3 and grown.to_text() == text
    assert ShardSet.parse(grown.to_text()) == grown
    assert ShardSet.parse("tcp://h:5555,tcp://h:5565; grown_from = 1").grown_from == 1
    assert ShardSet.parse("tcp://h:5555,tcp://h:5565").grown_from is None
    assert ShardSet.parse("tcp://h:5555,tcp://h:5565").to_text() == "tcp://h:5555,tcp://h:5565"
    for bad, says in (("tcp://h:5555,tcp://h:5565;grown_from=3", "1 to 2"),
                      ("tcp://h:5555,tcp://h:5565;grown_from=0", "1 to 2"),
                      ("tcp://h:5555,tcp://h:5565;grown_from=x", "grown_from=K"),
                      ("tcp://h:5555,tcp://h:5565;spread=2", "the only option")):
        with pytest.raises(ShardSetError, match=says):
            ShardSet.parse(bad)


def test_a_look_up_keeps_the_holder_refuses_two_and_names_a_missing_candidate():
    name = "rig-1"                  # its hash in a set of 4: shard 2; grown from 1 (or 2): shards 0 and 2
    for grown_from in (None, 1):
        assert Location(name, (3,), {0: "down"}).shard(4, grown_from) == 3    # held: there, whoever is down
        assert Location(name, (), {}).shard(4, grown_from) is None            # nowhere: its hash decides
        assert Location(name, (), {1: "down", 3: "down"}).shard(4, grown_from) is None   # they cannot hold it
        with pytest.raises(ShardUnavailable) as info:
            Location(name, (), {2: "no answer from tcp://h:5577", 3: "down"}).shard(4, grown_from)
        assert info.value.missing == {2: "no answer from tcp://h:5577"} and isinstance(info.value, DaemonTimeout)
        assert "shard 2" in str(info.value) and "tcp://h:5577" in str(info.value) and "shard 3" not in str(info.value)
    # shard 0 down: it may hold rig-1 only if the set grew from a size where rig-1 hashed to it
    assert Location(name, (), {0: "down"}).shard(4) is None
    assert Location(name, (), {0: "down"}).shard(4, grown_from=3) is None
    with pytest.raises(ShardUnavailable):
        Location(name, (), {0: "down"}).shard(4, grown_from=2)
    with pytest.raises(ShardConflict) as info:
        Location(name, (0, 2), {}).shard(4)
    assert info.value.holders == (0, 2) and info.value.code == ErrorCode.STREAM_EXISTS
    assert "shards 0, 2" in str(info.value)


@pytest.mark.parametrize("text, is_set", [
    ("tcp://127.0.0.1:5555", False), ("ipc:///run/actseg/ingest", False),
    ("tcp://a:5555,tcp://b:5555", True), ("tcp://a:1|tcp://a:2|tcp://a:3", True), ("tcp://a-{0..2}.s:5555", True)])
def test_a_string_is_a_shard_set_only_in_its_several_shard_forms(text, is_set):
    assert is_shard_set_text(text) is is_set
    assert (shard_set_or_none(text) is not None) is is_set


def test_a_shard_set_object_is_always_a_set():
    one = ShardSet.parse("tcp://127.0.0.1:5555")
    assert shard_set_or_none(one) is one
    assert len(shard_set_or_none("tcp://a-{0..2}.s:5555")) == 3


def parse(argv, monkeypatch, env=None):
    if env is None:
        monkeypatch.delenv(ENV, raising=False)
    else:
        monkeypatch.setenv(ENV, env)
    p = argparse.ArgumentParser()
    p.add_argument("--to", default=None)
    add_shards_option(p, "for the test")
    return shards_from_args(p.parse_args(argv), "to")


def test_shards_flag_environment_and_endpoint_flags(monkeypatch):
    three = "tcp://h:5555,tcp://h:5565,tcp://h:5575"
    assert parse([], monkeypatch) is None
    assert len(parse(["--shards", three], monkeypatch)) == 3
    assert len(parse([], monkeypatch, env=three)) == 3
    assert parse(["--to", "tcp://h:5555"], monkeypatch, env=three) is None     # an explicit daemon wins
    assert len(parse(["--shards", "tcp://h:7000"], monkeypatch, env=three)) == 1
    with pytest.raises(ShardOptionError, match="give --shards or --to, not both"):
        parse(["--shards", three, "--to", "tcp://h:5555"], monkeypatch)
    with pytest.raises(ShardOptionError, match=f"^{ENV}: 'nope'"):
        parse([], monkeypatch, env="tcp://h:5555,nope")
