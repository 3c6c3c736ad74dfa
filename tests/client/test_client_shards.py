"""The shard rules of the client without daemons: which shards can hold a stream, what a look-up decides, which
strings are shard sets, and how --shards and ACTSEG_SHARDS combine with a command's endpoint flags."""
import argparse

import pytest

from actseg.client.cli.shard_options import ENV, ShardOptionError, add_shards_option, shards_from_args
from actseg.client.errors import DaemonTimeout, ShardConflict, ShardUnavailable
from actseg.client.shard_target import is_shard_set_text, shard_set_or_none
from actseg.client.sharded_control import Location, candidate_shards
from actseg.protocol import ErrorCode
from actseg.protocol.shards import ShardSet, shard_for

NAMES = [f"rig-{i}" for i in range(300)]


def test_candidates_are_the_hash_of_every_set_size_up_to_now():
    # the SPEC's table: rig-1 is on shard 0, 0, 2, 2 of sets of 1..4 shards; rig-2 on 0, 1, 1, 1
    assert candidate_shards("rig-1", 4) == [0, 2] and candidate_shards("rig-2", 4) == [0, 1]
    for name in NAMES:
        c = candidate_shards(name, 4)
        assert c[0] == 0 and shard_for(name, 4) in c and c == sorted(set(c))
        # growing a set adds at most the new hash: the old candidates stay candidates
        assert set(candidate_shards(name, 3)) <= set(c) <= set(candidate_shards(name, 3)) | {shard_for(name, 4)}
    # the last shard of four is a candidate only for the streams that hash to it
    assert sum(3 in candidate_shards(n, 4) for n in NAMES) == sum(shard_for(n, 4) == 3 for n in NAMES)


def test_a_look_up_keeps_the_holder_refuses_two_and_names_a_missing_candidate():
    name = "rig-1"                  # candidates in a set of 4: shards 0 and 2
    assert Location(name, (3,), {0: "down"}).shard(4) == 3    # held: there, whoever else is down
    assert Location(name, (), {}).shard(4) is None            # nowhere: its hash decides
    assert Location(name, (), {1: "down", 3: "down"}).shard(4) is None     # they cannot hold it
    with pytest.raises(ShardUnavailable) as info:
        Location(name, (), {2: "no answer from tcp://h:5577", 3: "down"}).shard(4)
    assert info.value.missing == {2: "no answer from tcp://h:5577"} and isinstance(info.value, DaemonTimeout)
    assert "shard 2" in str(info.value) and "tcp://h:5577" in str(info.value) and "shard 3" not in str(info.value)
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
