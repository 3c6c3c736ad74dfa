"""The client side of sharding with three real daemons on loopback, laid out as `actseg serve --shards 3` lays them
out (ShardSet.on_one_host: shard i on base + 10·i, +1, +2).

Rigs send each stream to its hashed shard unless it is already open on another (a shard set that grew), and
then keep it there; a shard that does not answer stops an open that could need it, naming it, before anything is
sent; subscribers see every stream of every shard without gaps; the merged control lists and routes; a replay
through the shard set gives the numbers of `replay --local`.
"""
import asyncio
import os
import re
import subprocess
import threading
import time

import numpy as np
import pytest

from actseg.client.control import ControlClient
from actseg.client.daemon_process import DaemonProcess
from actseg.client.errors import DaemonError, ShardConflict, ShardUnavailable
from actseg.client.rig import AsyncRigPublisher, RigPublisher
from actseg.client.sharded_control import ShardedControlClient
from actseg.client.subscriber import AsyncSubscriber, Subscriber
from actseg.protocol import ErrorCode, StreamClosed, Update
from actseg.protocol.shards import ShardSet, candidate_shards, shard_for
from tests.helpers import CLI, DATA, REPO, finish, free_shard_set, motion, read_jsonl, without_incarnation

SHARDS = 3
STRIDE = 10
DIMS, DT = 3, 1 / 120
MODEL = dict(lag=10, max_hypotheses=32)
CONFIG = {"heartbeat": {"interval": 0.1}, "calibration": {"max_hold_s": 600.0}}
AMC = DATA / "cmu" / "86_01_excerpt.amc"
REPLAY_MODEL = ["--lag", "20", "--max-hypotheses", "64"]


@pytest.fixture(scope="module")
def layout():
    """The shard set of the three daemons, and one of four whose last shard nobody serves."""
    four = free_shard_set(SHARDS + 1, stride=STRIDE)
    return ShardSet(four.shards[:SHARDS]), four


@pytest.fixture(scope="module")
def daemons(layout):
    shards, _ = layout
    procs = [DaemonProcess(CONFIG, metrics=False,
                           args=["--ingest", s.ingest, "--publish", s.publish, "--control", s.control])
             for s in shards]
    errors = []

    def start(d):
        try:
            d.start()
        except Exception as exc:       # noqa: BLE001 - reported below, in the test's thread
            errors.append(exc)

    threads = [threading.Thread(target=start, args=(d,)) for d in procs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    try:
        assert not errors, errors
        yield procs
    finally:
        for d in procs:
            d.stop()


@pytest.fixture
def shards(layout, daemons):
    return layout[0]


def names_on(count: int, shard: int, k: int, prefix: str) -> list[str]:
    """k stream ids that a set of `count` shards hashes to `shard`."""
    out, i = [], 0
    while len(out) < k:
        name = f"{prefix}-{i}"
        if shard_for(name, count) == shard:
            out.append(name)
        i += 1
    return out


def listed_on(shard) -> set:
    with ControlClient(shard.control, timeout=5) as c:
        return {s["stream"] for s in c.list_streams()}


def collect_until_closed(sub, names, timeout=60.0):
    """Every message of `names` until each has closed: {stream: [messages]}."""
    got = {n: [] for n in names}
    closed = set()
    deadline = time.monotonic() + timeout
    while closed != set(names):
        assert time.monotonic() < deadline, f"closed only {sorted(closed)}"
        msg = sub.recv(timeout=1.0)
        if msg is None or getattr(msg, "stream", None) not in got:
            continue
        got[msg.stream].append(msg)
        if isinstance(msg, StreamClosed):
            closed.add(msg.stream)
    return got


def seqs_without_gaps(messages) -> bool:
    seqs = [m.seq for m in messages]
    return seqs == list(range(len(seqs)))


def test_streams_land_on_their_hashed_shards_and_the_subscriber_sees_all_of_them(shards):
    names = [n for i in range(SHARDS) for n in names_on(SHARDS, i, 2, "hashed")]
    X = motion(240, DIMS, seed=1)
    with Subscriber(shards, report_gaps=True) as sub, RigPublisher(shards, timeout=10) as rig:
        assert sub.wait_ready(20), sub.not_ready_reason(20)
        assert sub.heard == {0, 1, 2}
        for name in names:
            opened = rig.open(name, DIMS, DT, **MODEL)
            assert not opened.resumed and rig.shard_of[name] == shards.shard_for(name)
        for name in names:
            rig.send_batch(name, X[:120])
            rig.send_batch(name, X[120:])
        for i, shard in enumerate(shards):        # each daemon holds exactly its own two
            assert listed_on(shard) & set(names) == {n for n in names if shard_for(n, SHARDS) == i}
        with ShardedControlClient(shards, timeout=5) as control:
            listed = control.list_streams()
            assert listed.missing == {}
            assert {(r["stream"], r["shard"]) for r in listed.streams if r["stream"] in names} == \
                {(n, shard_for(n, SHARDS)) for n in names}
            status = control.status()
            assert status.totals["shards"] == status.totals["answered"] == SHARDS
            assert status.totals["streams"] >= len(names) and sorted(status.shards) == [0, 1, 2]
        for name in names:
            assert rig.close_stream(name).frames == 240
        got = collect_until_closed(sub, names)
    assert sub.gaps == []
    for name, messages in got.items():
        assert seqs_without_gaps(messages), name
        assert sub.shard_of[name] == shard_for(name, SHARDS)
        # 120 Hz analysed at 30 Hz: 240 frames are 60 analysis frames, a row of an update each
        assert sum(m.p.shape[0] for m in messages if isinstance(m, Update)) == 60


def test_a_stream_open_on_another_shard_is_found_and_kept(shards):
    """The set grew from two shards to three: a stream opened on shard_for(s, 2) stays there, though the hash of
    three now says shard 2, until it closes."""
    (name,) = [n for n in (f"moved-{i}" for i in range(200)) if shard_for(n, 2) != shard_for(n, 3)][:1]
    old_shard, new_shard = shard_for(name, 2), shard_for(name, 3)
    X = motion(200, DIMS, seed=2)
    with RigPublisher(ShardSet(shards.shards[:2]), timeout=10) as before:
        before.open(name, DIMS, DT, **MODEL)
        before.send_batch(name, X[:100])
        before.flush(name)
        assert before.shard_of[name] == old_shard
    # that rig is gone (a restart, a new configuration); the stream is still open on its shard
    with RigPublisher(shards, timeout=10) as after:
        opened = after.open(name, DIMS, DT, **MODEL)
        assert opened.resumed and opened.next_counter == 100
        assert after.shard_of[name] == old_shard
        after.send_batch(name, X[100:])
        assert name in listed_on(shards[old_shard]) and name not in listed_on(shards[new_shard])
        assert after.close_stream(name).frames == 200
    assert name not in listed_on(shards[old_shard])
    # closed, it opens on its hashed shard next time
    with RigPublisher(shards, timeout=10) as again:
        again.open(name, DIMS, DT, **MODEL)
        assert again.shard_of[name] == new_shard and name in listed_on(shards[new_shard])
        again.close_stream(name)


def test_a_shard_that_does_not_answer_is_named_and_nothing_is_opened(layout, daemons):
    _, four = layout          # shard 3 of these four has no daemon
    blocked = next(n for n in (f"blocked-{i}" for i in range(200)) if shard_for(n, 4) == 3)
    free = next(n for n in (f"free-{i}" for i in range(200)) if 3 not in candidate_shards(n, 4))
    with RigPublisher(four, timeout=1.0) as rig:
        with pytest.raises(ShardUnavailable) as info:
            rig.open(blocked, DIMS, DT, **MODEL)
        assert info.value.stream == blocked and sorted(info.value.missing) == [3]
        assert "shard 3" in str(info.value) and four[3].control in str(info.value)
        assert blocked not in rig.core.streams and blocked not in rig.shard_of
        assert 3 not in rig.socks                 # nothing was sent towards the missing shard
        for shard in four.shards[:3]:
            assert blocked not in listed_on(shard)
        # a stream the missing shard cannot hold (it was never its hash for any size up to four) still opens
        rig.open(free, DIMS, DT, **MODEL)
        assert rig.shard_of[free] == shard_for(free, 4) != 3
        rig.close_stream(free)
    with ShardedControlClient(four, timeout=1.0) as control:
        listed = control.list_streams()
        assert sorted(listed.missing) == [3] and four[3].control in listed.missing[3]
        status = control.status()
        assert status.totals["shards"] == 4 and status.totals["answered"] == 3 and sorted(status.missing) == [3]


def test_shard_0_down_stops_only_its_own_streams_unless_the_set_grew_under_open_streams(layout, daemons):
    _, four = layout
    # the same daemons with the unserved shard first: shard 0 of this set does not answer
    first_down = ShardSet((four[3], *four.shards[:3]))
    name = next(n for n in (f"zero-down-{i}" for i in range(200)) if shard_for(n, 4) != 0)
    grown = ShardSet(first_down.shards, grown_from=1)
    assert candidate_shards(name, 4) == [shard_for(name, 4)] and 0 in grown.candidates(name)
    with RigPublisher(grown, timeout=1.0) as rig:      # it may be open on shard 0 from when the set had one shard
        with pytest.raises(ShardUnavailable) as info:
            rig.open(name, DIMS, DT, **MODEL)
        assert sorted(info.value.missing) == [0] and name not in rig.shard_of
    with RigPublisher(first_down, timeout=1.0) as rig:  # a set that did not grow: shard 0 cannot hold it
        rig.open(name, DIMS, DT, **MODEL)
        assert rig.shard_of[name] == shard_for(name, 4) != 0
        rig.send_batch(name, motion(40, DIMS, seed=4))
        assert rig.close_stream(name).frames == 40


def test_a_stream_open_on_two_shards_is_refused_naming_both(shards):
    name = "twice"
    direct = [RigPublisher(shards[i].ingest, timeout=10) for i in (0, 2)]   # rigs that did not look
    try:
        for rig in direct:
            rig.open(name, DIMS, DT, **MODEL)
        with RigPublisher(shards, timeout=5) as rig:
            with pytest.raises(ShardConflict) as info:
                rig.open(name, DIMS, DT, **MODEL)
            assert info.value.holders == (0, 2) and 1 not in rig.socks
        with ShardedControlClient(shards, timeout=5) as control:
            with pytest.raises(ShardConflict):
                control.close_stream(name)
    finally:
        for rig in direct:
            rig.close_stream(name)
            rig.close()


def test_merged_control_snapshot_and_close_go_to_the_holder(shards):
    name = names_on(SHARDS, 1, 1, "routed")[0]
    with RigPublisher(shards, timeout=10) as rig, ShardedControlClient(shards, timeout=5) as control:
        rig.open(name, DIMS, DT, **MODEL)
        rig.send_batch(name, motion(80, DIMS, seed=3))
        rig.flush(name)
        snap = control.snapshot(name)
        assert snap.stream == name and snap.next_counter == 80
        closed = control.close_stream(name)
        assert closed.frames == 80 and name not in listed_on(shards[1])
        with pytest.raises(DaemonError) as info:
            control.snapshot(name)
        assert info.value.code == ErrorCode.UNKNOWN_STREAM


def test_async_rig_and_subscriber_over_the_shard_set(shards):
    names = [names_on(SHARDS, i, 1, "async")[0] for i in range(SHARDS)]
    X = motion(120, DIMS, seed=4)

    async def scenario():
        sub = AsyncSubscriber(shards, names, report_gaps=True)
        rig = AsyncRigPublisher(shards, timeout=10)
        try:
            assert await sub.wait_ready(20)
            for name in names:
                await rig.open(name, DIMS, DT, **MODEL)
                await rig.send_batch(name, X)
            for name in names:
                assert (await rig.close_stream(name)).frames == 120
            closed, seen = set(), {n: [] for n in names}
            deadline = time.monotonic() + 60
            while closed != set(names) and time.monotonic() < deadline:
                msg = await sub.recv(timeout=1.0)
                if msg is not None and msg.stream in seen:
                    seen[msg.stream].append(msg)
                    if isinstance(msg, StreamClosed):
                        closed.add(msg.stream)
            return rig.shard_of, seen, sub.shard_of, sub.gaps
        finally:
            rig.close()
            sub.close()

    _held, seen, sub_shards, gaps = asyncio.run(scenario())
    assert gaps == []
    for name in names:
        assert seqs_without_gaps(seen[name]) and isinstance(seen[name][-1], StreamClosed)
        assert sub_shards[name] == shard_for(name, SHARDS)


def run_cli(args, env=None, timeout=180):
    res = subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout,
                         env=None if env is None else dict(os.environ, **env))
    assert res.returncode == 0, res.stderr
    return res


def test_replay_through_the_shards_equals_replay_local(shards, tmp_path):
    text = shards.to_text()
    stream = "amc-sharded"
    watched, local = tmp_path / "watch.jsonl", tmp_path / "local.jsonl"
    # watch takes the shard set from the environment, replay from --shards
    watch = subprocess.Popen([*CLI, "watch", "--stream", stream, "--jsonl", str(watched), "--until-closed",
                              "--idle-timeout", "60"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                             env=dict(os.environ, ACTSEG_SHARDS=text))
    line = watch.stderr.readline()
    assert "subscribed" in line and text in line, line
    res = run_cli(["replay", str(AMC), "--channels", "arms", "--shards", text, "--stream", stream, "--speed", "max",
                   "--batch", "5", *REPLAY_MODEL])
    assert text in res.stderr
    finish(watch)
    run_cli(["replay", str(AMC), "--channels", "arms", "--local", "--jsonl", str(local), "--stream", stream,
             "--batch", "5", *REPLAY_MODEL])
    through, alone = read_jsonl(watched), read_jsonl(local)
    assert [x["frame"] for x in alone if x["type"] == "update"] == list(range(0, 360, 4))
    assert without_incarnation(through) == without_incarnation(alone)


def test_streams_command_over_the_shards(shards):
    import json
    name = names_on(SHARDS, 2, 1, "cli")[0]
    with RigPublisher(shards, timeout=10) as rig:
        rig.open(name, DIMS, DT, **MODEL)
        rig.send_batch(name, motion(40, DIMS, seed=5))
        rig.flush(name)
        listed = json.loads(run_cli(["streams", "list", "--shards", shards.to_text(), "--json"]).stdout)
        assert listed["missing"] == {}
        assert [(r["shard"], r["frames"]) for r in listed["streams"] if r["stream"] == name] == [(2, 40)]
        table = run_cli(["streams", "list"], env={"ACTSEG_SHARDS": shards.to_text()}).stdout
        assert any(line.split()[:2] == ["2", name] for line in table.splitlines())
        out = run_cli(["streams", "close", name, "--shards", shards.to_text()]).stdout
        assert f"closed stream {name}: 40 frames absorbed" in out


def test_the_readme_shard_snippet_runs_and_prints_what_the_readme_says(shards, capsys):
    readme = (REPO / "README.md").read_text()
    (snippet,) = [b for b in re.findall(r"^```python\n(.*?)^```", readme, re.MULTILINE | re.DOTALL)
                  if "ShardSet.parse" in b]
    written = re.search(r'ShardSet\.parse\("([^"]+)"\)', snippet).group(1)
    exec(compile(snippet.replace(written, shards.to_text()), "README.md: shards", "exec"), {"__name__": "__readme__"})
    printed = capsys.readouterr().out.splitlines()
    assert printed == ["left-arm on shard 2", "right-arm on shard 0", "torso on shard 1"]
    assert all(f"`{line}`" in readme for line in printed)
