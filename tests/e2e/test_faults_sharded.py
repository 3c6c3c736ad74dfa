"""Issue 19 item 5: faults of a sharded deployment, end to end with real processes on loopback.

Three independent `actseg serve` daemons, each with its own ports (ShardSet.on_one_host: the layout of
`actseg serve --shards 3`) and its own state directory; twelve streams of real joint angles (the bundled CMU
excerpts, 120 Hz) placed on them by rendezvous hashing of their ids (3, 4 and 5 streams per shard), each sent at
twice real time by its shard's RigPublisher, one Subscriber on each shard's publish socket. One shard is killed
with SIGKILL mid-run and started again on the same ports and state directory, at once or after staying down
for 2 s while the others go on. Then:

* the killed shard's streams end with exactly the messages of an uninterrupted run (the daemon's pipeline run
  in-process on the same frames, message for message, as `replay --local` does), bit for bit; nothing that was
  acknowledged is lost, and the rig re-sent just what the checkpoints lacked;
* the other shards' streams are untouched: all their messages, identical, without a sequence gap, and their
  update latency while the shard is away stays within a generous bound of what it was before;
* only the killed shard's subscriber sees the restart (its daemon's heartbeats stop, then come from a new
  process; the streams keep their incarnations, SPEC "Checkpoints and restarts"), and it catches up by
  snapshot (the Clone pattern): each snapshot equals the uninterrupted stream's state at the same counter.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pytest

from actseg.client.daemon_process import DaemonProcess
from actseg.client.jsonl import lines
from actseg.client.local_replay import local_session
from actseg.client.readers import load_recording
from actseg.client.replay_input import ReplayInput, batches
from actseg.client.rig import RigPublisher
from actseg.client.subscriber import SequenceGap, Subscriber
from actseg.protocol import DaemonHeartbeat, Frames, StreamClosed, Update
from tests.helpers import DATA, free_shard_set, quick_reconnect_context

STREAMS = tuple(f"rig-{i}" for i in range(12))
RECORDINGS = ("86_01_excerpt.amc", "13_29_excerpt.amc")
PRESETS = ("arms", "legs")                       # 8 joint angles each
# The default analysis (30 Hz of 120 Hz input: 4 input frames per analysis frame) with the preset model fixed (no
# calibration fit running in the background); every message carries two analysis frames' worth of input frames.
SETTINGS = {"lag": 6, "max_hypotheses": 32, "calibrate": False}
BLOCK = 8
FPS, SPEED = 120, 2.0
MAX_SECONDS = 600.0                              # a stream runs until the test stops it, at most this long
CONFIG = {"checkpoint": {"every_frames": 100, "every_seconds": 0.25}, "heartbeat": {"interval": 0.1},
          "engine": {"workers": 1}}             # three daemons on a 2-core machine: one engine thread each
WARM_UP = 2.5        # seconds the fleet runs undisturbed before the kill (the latency it is compared with)
AFTER = 0.5          # seconds it runs on once the restarted shard has caught up
# The other shards' latency while one is away may grow by what its restart costs the shared CPU (importing the
# package, then re-processing what its rigs re-send), up to a floor a loaded 2-core machine reaches anyway; a
# shard that waited on the dead one would show latencies of the outage's length (seconds).
LATENCY_FLOOR = 0.25


@dataclass(frozen=True)
class JointAngles:
    """A stream's frames: one of the CMU excerpts (two trials, arms or legs) played forward and backward in turn
    (no jump where it turns), for as long as the stream runs, from the stream's own starting frame."""
    loop: np.ndarray
    start: int
    dt: float
    channels: list

    def frames(self, first: int, n: int) -> np.ndarray:
        return self.loop[(self.start + first + np.arange(n)) % len(self.loop)]


@lru_cache(maxsize=None)
def _recording(name: str, preset: str):
    return load_recording(DATA / "cmu" / name, channels=preset)


def joint_angles(k: int) -> JointAngles:
    rec = _recording(RECORDINGS[k % 2], PRESETS[k // 2 % 2])
    return JointAngles(np.concatenate([rec.X, rec.X[::-1]]), 120 * (k // 4), rec.dt, list(rec.channels))


def published(msg) -> list[dict]:
    """A published message as its JSON lines, without the fields in which a live and a local run differ: the
    incarnation (each opening draws its own) and the source timestamps (the rig's clock, the input's)."""
    return [{k: v for k, v in row.items() if k not in ("incarnation", "ts")} for row in lines(msg)]


def snapshot_state(snap) -> dict:
    """A snapshot's fields but its incarnation, arrays as lists."""
    return {f.name: (v.tolist() if isinstance(v, np.ndarray) else v)
            for f in snap.FIELDS if f.name != "incarnation" for v in [getattr(snap, f.name)]}


@dataclass
class Uninterrupted:
    messages: dict       # seq -> published(message)
    snapshots: dict      # next_counter after a message of the rig -> snapshot_state of the stream then


def uninterrupted(stream: str, angles: JointAngles, n: int) -> Uninterrupted:
    """The stream's first n frames as a daemon that never stopped runs them: its pipeline in-process
    (client/local_replay.py), fed the rig's messages as they were sent, and the snapshot the stream would answer
    after each."""
    inp = ReplayInput(angles.frames(0, n), angles.dt, angles.channels, np.arange(n), np.arange(n) * angles.dt,
                      stream)
    session = local_session(inp, stream, SETTINGS)
    msgs, snapshots = list(session.open_messages()), {}
    for counter, ts, x, _start, _end in batches(inp, BLOCK):
        msgs += session.process(Frames(stream, counter, ts, x)).published
        snapshots[session.next_counter] = snapshot_state(session.snapshot())
    msgs += session.close("close")
    return Uninterrupted({m.seq: published(m) for m in msgs}, snapshots)


class ShardRigs(threading.Thread):
    """One RigPublisher on a shard's ingest: opens the shard's streams, then sends each a message of BLOCK frames
    every BLOCK / (FPS * SPEED) seconds (timestamped with the wall clock) until `stop` is set, then closes them
    (which waits for every frame to be acknowledged)."""

    def __init__(self, endpoint: str, streams: list[str], data: dict, stop: threading.Event):
        super().__init__(daemon=True)
        self.streams, self.data, self.stop = streams, data, stop
        self.rig = RigPublisher(endpoint, timeout=30)
        self.opened = threading.Event()
        self.closed: dict = {}
        self.error: BaseException | None = None

    def run(self):
        try:
            for s in self.streams:
                angles = self.data[s]
                self.rig.open(s, len(angles.channels), angles.dt, angles.channels, **SETTINGS)
            self.opened.set()
            period, start = BLOCK / (FPS * SPEED), time.monotonic()
            for i in range(int(MAX_SECONDS / period)):
                if self.stop.is_set():
                    break
                wait = start + i * period - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                for s in self.streams:
                    self.rig.send_batch(s, self.data[s].frames(i * BLOCK, BLOCK))
            for s in self.streams:
                self.closed[s] = self.rig.close_stream(s, timeout=60)
        except BaseException as exc:       # reported by the test, which reads it after join()
            self.error = exc
        finally:
            self.opened.set()
            self.rig.close()

    def counters(self, stream: str) -> tuple[int, int]:
        """(the highest counter acknowledged durably, frames sent) of an open stream."""
        st = self.rig.core.streams[stream]
        return st.acked, st.frames_sent


class ShardWatcher(threading.Thread):
    """One Subscriber on a shard's publish socket for the shard's streams, until all of them closed: every
    message it delivers (it drops re-published ones it already had) with the wall-clock time of its receipt,
    the gaps it reports, the daemon heartbeats. When the daemon restarts (a heartbeat from a process that started
    at another time: its clock less its uptime) it catches up on each stream by snapshot."""

    def __init__(self, shard, streams: list[str], context):
        super().__init__(daemon=True)
        self.streams = streams
        self.sub = Subscriber(shard.publish, streams, control=shard.control, context=context, report_gaps=True,
                              include_heartbeats=True)
        self.received: dict = {s: [] for s in streams}     # stream -> [(time.time(), message)]
        self.gaps: list[SequenceGap] = []
        self.heartbeats: list = []                          # [(time.time(), when the daemon started)]
        self.restarts: list[float] = []
        self.snapshots: dict = {}                           # stream -> the SnapshotReply taken at the restart
        self.give_up = threading.Event()
        self.error: BaseException | None = None

    def run(self):
        open_streams = set(self.streams)
        try:
            while open_streams and not self.give_up.is_set():
                m = self.sub.recv(timeout=0.1)
                now = time.time()
                if m is None:
                    continue
                if isinstance(m, DaemonHeartbeat):
                    began = m.t - m.uptime
                    if self.heartbeats and abs(began - self.heartbeats[-1][1]) > 0.5:
                        self.restarts.append(now)
                        for s in self.streams:
                            self.snapshots[s] = self.sub.catch_up(s)
                    self.heartbeats.append((now, began))
                elif isinstance(m, SequenceGap):
                    self.gaps.append(m)
                else:
                    self.received[m.stream].append((now, m))
                    if isinstance(m, StreamClosed):
                        open_streams.discard(m.stream)
        except BaseException as exc:
            self.error = exc
        finally:
            self.sub.close()

    def last_frame(self, stream: str, since: float) -> int:
        """The last frame of the updates received from `since` on (-1: none)."""
        return max((m.frame + (len(m.p) - 1) * m.step for t, m in list(self.received[stream])
                    if isinstance(m, Update) and t >= since), default=-1)

    def latencies(self, since: float, until: float) -> list[float]:
        """Seconds from the send of each update's last frame to its receipt, for receipts in [since, until)."""
        return [t - float(m.ts[-1]) for s in self.streams for t, m in list(self.received[s])
                if isinstance(m, Update) and since <= t < until]


class Fleet:
    """Three daemons on the ports of ShardSet.on_one_host, each with its own state directory. A killed one is
    replaced by a new process on the same ports and directory, as a supervisor restarts a crashed shard."""

    def __init__(self, root):
        self.shards = free_shard_set(3)
        self.args = [["--ingest", sh.ingest, "--publish", sh.publish, "--control", sh.control,
                      "--state-dir", str(root / f"shard-{i}")] for i, sh in enumerate(self.shards)]
        self.daemons = [DaemonProcess(CONFIG, args=a) for a in self.args]

    def start(self) -> None:
        """Start every daemon side by side (each start imports the package and loads the compiled kernels)."""
        errors = []

        def start(d):
            try:
                d.start()
            except BaseException as exc:
                errors.append(exc)

        threads = [threading.Thread(target=start, args=(d,)) for d in self.daemons]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if errors:
            raise errors[0]

    def restart(self, i: int) -> DaemonProcess:
        self.daemons[i].stop()               # (a killed one: only its scratch directory is left to remove)
        self.daemons[i] = DaemonProcess(CONFIG, args=self.args[i]).start()
        return self.daemons[i]

    def stop(self) -> None:
        for d in self.daemons:
            d.stop()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    shards = Fleet(tmp_path_factory.mktemp("shards"))
    try:
        shards.start()
        yield shards
    finally:
        shards.stop()


@dataclass
class Outage:
    """What one run with a shard killed and restarted saw."""
    victim: int
    placed: dict                       # shard -> its streams
    data: dict                         # stream -> its JointAngles
    frames: dict                       # stream -> frames sent in all
    closed: dict                       # stream -> the rig's `closed`
    watchers: list
    acked_at_kill: dict                # victim's stream -> highest counter acknowledged durably before the kill
    sent_at_kill: dict                 # victim's stream -> frames sent before the kill
    restored: dict                     # victim's stream -> next_counter its checkpoint restored
    restored_streams: list
    taken_after_restart: float         # frames the restarted daemon took in
    started: float
    killed: float
    restarted: float
    caught_up: float
    finished: float                    # every stream closed and seen closed


def run_with_a_shard_killed(fleet: Fleet, victim: int, stay_down: float) -> Outage:
    for i, d in enumerate(fleet.daemons):       # an earlier test that failed half-way may have left one dead
        if d.proc.poll() is not None:
            fleet.restart(i)
    shards = fleet.shards
    placed = {i: [s for s in STREAMS if shards.shard_for(s) == i] for i in range(len(shards))}
    data = {s: joint_angles(k) for k, s in enumerate(STREAMS)}
    ctx = quick_reconnect_context()
    stop = threading.Event()
    rigs, watchers = [], []
    try:
        watchers = [ShardWatcher(sh, placed[i], ctx) for i, sh in enumerate(shards)]
        for w in watchers:
            assert w.sub.wait_ready(20), w.sub.not_ready_reason(20)
            w.start()
        rigs = [ShardRigs(sh.ingest, placed[i], data, stop) for i, sh in enumerate(shards)]
        for r in rigs:
            r.start()
        for r in rigs:
            assert r.opened.wait(30) and r.error is None, r.error
        started = time.time()
        deadline = started + 30
        # the victim's streams each have a durable acknowledgement (a checkpoint) before the kill
        while time.time() < started + WARM_UP or min(rigs[victim].counters(s)[0] for s in placed[victim]) < 0:
            assert time.time() < deadline, "no checkpoint of the victim's streams within 30 s"
            assert all(r.error is None for r in rigs), [r.error for r in rigs]
            time.sleep(0.05)
        at_kill = {s: rigs[victim].counters(s) for s in placed[victim]}
        fleet.daemons[victim].kill()                                # SIGKILL: no final checkpoint
        killed = time.time()
        time.sleep(stay_down)
        restarted_daemon = fleet.restart(victim)
        restarted = time.time()
        deadline = restarted + 40
        # caught up: each of its streams published past the last frame its rig had sent before the kill
        while any(watchers[victim].last_frame(s, restarted) < at_kill[s][1] - BLOCK for s in placed[victim]):
            assert time.time() < deadline, "the restarted shard did not catch up within 40 s"
            assert all(r.error is None for r in rigs), [r.error for r in rigs]
            time.sleep(0.02)
        caught_up = time.time()
        time.sleep(AFTER)
        stop.set()
        for r in rigs:
            r.join(90)
            assert not r.is_alive() and r.error is None, r.error
        for w in watchers:
            w.join(60)
            assert not w.is_alive() and w.error is None, w.error
        finished = time.time()
        restored = {r["stream"]: r["next_counter"] for r in restarted_daemon.logs()
                    if r.get("msg") == "stream restored from its checkpoint"}
        taken = restarted_daemon.metric("actseg_frames_in_total")
        restored_streams = restarted_daemon.ready["restored_streams"]
    finally:
        stop.set()
        for w in watchers:
            w.give_up.set()
        for t in rigs + watchers:
            if t.is_alive():
                t.join(10)
        ctx.term()
    closed = {s: c for r in rigs for s, c in r.closed.items()}
    return Outage(victim, placed, data, frames={s: c.next_counter for s, c in closed.items()}, closed=closed,
                  watchers=watchers, acked_at_kill={s: acked for s, (acked, _sent) in at_kill.items()},
                  sent_at_kill={s: sent for s, (_acked, sent) in at_kill.items()}, restored=restored,
                  restored_streams=restored_streams, taken_after_restart=taken, started=started, killed=killed,
                  restarted=restarted, caught_up=caught_up, finished=finished)


def p99(values) -> float:
    return float(np.percentile(values, 99))


def check_outage(run: Outage) -> dict:
    """Every assertion of the module's docstring; returns the latency and gap figures for the report."""
    victim, watchers = run.victim, run.watchers
    checking = time.time()
    assert [len(run.placed[i]) for i in range(3)] == [3, 4, 5]
    assert sorted(run.closed) == sorted(STREAMS)
    figures = {}
    for i, w in enumerate(watchers):
        for s in run.placed[i]:
            n = run.frames[s]
            assert n % BLOCK == 0 and run.closed[s].frames == n
            want = uninterrupted(s, run.data[s], n)
            got = [m for _t, m in w.received[s]]
            seqs = [m.seq for m in got]
            assert seqs == sorted(set(seqs)), f"{s}: messages twice or out of order"
            assert len({m.incarnation for m in got}) == 1, f"{s}: the restart changed its incarnation"
            for m in got:                                          # bit for bit, the uninterrupted messages
                assert published(m) == want.messages[m.seq], (s, m.seq)
            missing = sorted(set(want.messages) - set(seqs))
            if i != victim:
                assert missing == [] and not [g for g in w.gaps if g.stream == s], s
                continue
            snap = w.snapshots[s]
            assert snap.incarnation == got[0].incarnation
            assert snapshot_state(snap) == want.snapshots[snap.next_counter], s
            # whatever the subscriber missed around the kill the snapshot holds; nothing after it is missing
            assert all(seq <= snap.seq for seq in missing), (s, missing, snap.seq)
            assert isinstance(got[-1], StreamClosed) and published(got[-1]) == want.messages[max(want.messages)]
            # nothing acknowledged is lost: the checkpoint holds at least what the rig was told was durable ...
            assert run.acked_at_kill[s] + 1 <= run.restored[s] <= run.sent_at_kill[s] < n, s
            assert snap.next_counter >= run.restored[s]
            figures[s] = {"missing_around_the_kill": len(missing), "acked": run.acked_at_kill[s],
                          "restored": run.restored[s], "sent_at_kill": run.sent_at_kill[s]}
    assert sorted(run.restored_streams) == sorted(run.placed[victim])
    # ... and the rig re-sent exactly what the checkpoints lacked, then the rest
    assert run.taken_after_restart == sum(run.frames[s] - run.restored[s] for s in run.placed[victim])
    # only the victim's subscriber saw a restart; the others' heartbeats never paused
    for i, w in enumerate(watchers):
        beats = [t for t, _u in w.heartbeats]
        silence = max(np.diff(beats))
        if i == victim:
            assert len(w.restarts) == 1 and set(w.snapshots) == set(run.placed[i])
            assert silence >= run.restarted - run.killed - 0.2
        else:
            assert w.restarts == [] and not w.gaps and silence < 2.0, (i, silence)
        figures[f"shard {i} longest heartbeat silence s"] = round(float(silence), 3)
    # the other shards' latency while the victim is away (killed .. caught up) against before
    before = [x for i, w in enumerate(watchers) if i != victim for x in w.latencies(run.started + 0.5, run.killed)]
    during = [x for i, w in enumerate(watchers) if i != victim for x in w.latencies(run.killed, run.caught_up)]
    assert len(before) >= 100 and len(during) >= 100, (len(before), len(during))
    figures.update({"p50 before ms": 1e3 * float(np.median(before)), "p99 before ms": 1e3 * p99(before),
                    "p50 during ms": 1e3 * float(np.median(during)), "p99 during ms": 1e3 * p99(during),
                    "max during ms": 1e3 * max(during), "updates before": len(before), "updates during": len(during),
                    "down s": run.restarted - run.killed, "caught up s after restart": run.caught_up - run.restarted,
                    "closing s": run.finished - run.caught_up - AFTER, "checking s": time.time() - checking})
    print(f"shard {victim} killed: {figures}")         # the figures, for `pytest -s`
    assert p99(during) <= max(3 * p99(before), LATENCY_FLOOR), figures
    assert max(during) < (run.restarted - run.killed) / 2, figures
    return figures


def test_a_shard_killed_and_restarted_at_once_loses_nothing_and_disturbs_no_other(fleet):
    check_outage(run_with_a_shard_killed(fleet, victim=1, stay_down=0.0))


def test_a_shard_down_for_two_seconds_while_the_others_go_on(fleet):
    run = run_with_a_shard_killed(fleet, victim=2, stay_down=2.0)
    check_outage(run)
    # the others carried on while it was down
    assert all(len(w.latencies(run.killed, run.killed + 2.0)) >= 50 for i, w in enumerate(run.watchers) if i != 2)
