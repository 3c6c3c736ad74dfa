"""A sharded rig across a shard's crash: two daemons on the on_one_host ports, each with its own state directory;
shard 1 is killed with SIGKILL and started again on the same ports and directory. The rig keeps each stream on
its shard (the one on shard 1 resumes there from its checkpoint, the one on shard 0 never notices), every frame
ends up absorbed, and a subscriber of the shard set sees no gap in the stream of the shard that stayed up."""
import time


from actseg.client.daemon_process import DaemonProcess
from actseg.client.rig import RigPublisher
from actseg.client.subscriber import Subscriber
from actseg.protocol import StreamClosed, Update
from tests.e2e.test_shards_client import DIMS, DT, MODEL, collect_until_closed, names_on
from tests.helpers import free_shard_set, motion, quick_reconnect_context

CONFIG = {"heartbeat": {"interval": 0.1}, "checkpoint": {"every_frames": 10, "every_seconds": 0.2}}
T, BATCH = 400, 10


def wait_durable(rig, stream, counter, timeout=30.0):
    """Until the daemon acknowledges as checkpointed every frame up to `counter` (a processed frame not yet
    checkpointed is lost with the daemon: the rig re-sends it, but a stream with no checkpoint at all is gone)."""
    deadline = time.monotonic() + timeout
    while rig.core.streams[stream].acked < counter:
        assert time.monotonic() < deadline, f"{stream}: durable only up to {rig.core.streams[stream].acked}"
        rig.heartbeat(stream)
        time.sleep(0.05)


def started_at(heartbeat) -> float:
    """When the daemon that sent this heartbeat started (wall clock)."""
    return heartbeat.t - heartbeat.uptime


def shard_args(shard, state_dir):
    return ["--ingest", shard.ingest, "--publish", shard.publish, "--control", shard.control,
            "--state-dir", str(state_dir)]


def test_a_shard_killed_and_restarted_keeps_its_streams_and_the_others_see_nothing(tmp_path):
    shards = free_shard_set(2)
    args = [shard_args(s, tmp_path / f"state-{i}") for i, s in enumerate(shards)]
    daemons = [DaemonProcess(CONFIG, args=a, metrics=False).start() for a in args]
    kept, crashed = names_on(2, 0, 1, "up")[0], names_on(2, 1, 1, "down")[0]
    X = motion(T, DIMS, seed=11)
    ctx = quick_reconnect_context()            # back on the restarted shard at once
    try:
        with Subscriber(shards, report_gaps=True, context=ctx) as sub, \
                RigPublisher(shards, timeout=30, context=ctx) as rig:
            assert sub.wait_ready(20), sub.not_ready_reason(20)
            for name in (kept, crashed):
                assert rig.open(name, DIMS, DT, **MODEL).durable
            for i in range(0, T // 2, BATCH):
                for name in (kept, crashed):
                    rig.send_batch(name, X[i:i + BATCH])
            for name in (kept, crashed):
                wait_durable(rig, name, T // 2 - 1)
            got = {kept: [], crashed: []}
            started = started_at(sub.shard_heartbeats[1])
            daemons[1].kill()
            daemons[1].stop()
            daemons[1] = DaemonProcess(CONFIG, args=args[1], metrics=False).start()
            # the subscription is back once a heartbeat of the restarted shard (a later start) arrives
            deadline = time.monotonic() + 20
            while started_at(sub.shard_heartbeats[1]) < started + 1.0:
                assert time.monotonic() < deadline, "no heartbeat from the restarted shard"
                msg = sub.recv(timeout=0.1)
                if msg is not None and getattr(msg, "stream", None) in got:
                    got[msg.stream].append(msg)
            for i in range(T // 2, T, BATCH):
                for name in (kept, crashed):
                    rig.send_batch(name, X[i:i + BATCH])
            assert rig.shard_of == {kept: 0, crashed: 1}
            closed = {name: rig.close_stream(name).frames for name in (kept, crashed)}
            for name, messages in collect_until_closed(sub, [kept, crashed]).items():
                got[name] += messages
        assert closed == {kept: T, crashed: T}
        assert [g for g in sub.gaps if g.stream == kept] == []
        seqs = [m.seq for m in got[kept]]
        assert seqs == list(range(len(seqs))) and isinstance(got[kept][-1], StreamClosed)
        # the restarted shard re-published from its checkpoint: every analysis frame of its stream arrived
        for name in (kept, crashed):
            rows = {m.frame + i * m.step for m in got[name] if isinstance(m, Update) for i in range(m.p.shape[0])}
            assert rows == set(range(0, T, 4)), name
    finally:
        for d in daemons:
            d.stop()
        ctx.term()
