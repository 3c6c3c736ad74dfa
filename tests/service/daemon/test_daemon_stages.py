"""The pipeline's lean path for decimated streams and its per-stage metrics (service/daemon/pipeline.py).

A frames message that only fills its stream's block in progress is admitted without the engine, event and
publish machinery (StreamSession.admit_into_block): what rigs and subscribers get must not change, byte for
byte, and every stage's time and message count is exposed as actseg_stage_{seconds,messages}_total{stage}."""
import itertools
from unittest import mock

import numpy as np
import pytest

from actseg.protocol import REPLY, Close, Heartbeat, Open, decode, encode
from actseg.protocol.codec import encode_frames
from actseg.service.daemon.config import config_from_dict
from actseg.service.daemon.engine_pool import EnginePool
from actseg.service.daemon.metrics import STAGES
from actseg.service.daemon.pipeline import Pipeline
from actseg.service.stream.session import StreamSession
from tests.service.daemon.test_daemon_metrics import samples
from tests.service.daemon.test_reliability_fuzz import FakePub, FakeRouter

DT = 1 / 120          # with analysis_fps 30: decimation 4, an analysis frame every 4th input frame
CONFIG = {"model": {"max_hypotheses": 16, "order": 2, "noise_sd": 0.05, "coef_var": 160.0, "hazard": 1 / 30,
                    "lag": 6, "analysis_fps": 30.0},
          "limits": {"max_streams": 8, "max_gap_frames": 40, "ack_interval": 0.0, "stream_idle_timeout": 0.0}}


def make_pipeline(workers: int = 1) -> Pipeline:
    d = Pipeline(config_from_dict(CONFIG))
    d.ingest_raw, d.pub_raw = FakeRouter(), FakePub()
    d.pool = EnginePool(workers)
    return d


def stage(d: Pipeline, name: str, what: str = "messages") -> float:
    return samples(d.metrics)[(f"actseg_stage_{what}_total", (("stage", name),))]


def pump(d: Pipeline, messages) -> None:
    d.ingest_raw.inbox.extend([list(m) for m in messages])
    while d.ingest_raw.inbox or d.backlog:
        d.drain(d.ingest_raw)
    d.flush_outbox()


def test_every_stage_counts_its_messages_and_its_time():
    d = make_pipeline()
    rng = np.random.default_rng(0)
    pump(d, [[b"A", encode(Open("s", 3, DT))]])
    assert d.sessions["s"].step == 4
    opened = len(d.pub_raw.sent)                          # stream_opened, stream_profile
    n = 40
    X = np.cumsum(rng.normal(scale=0.1, size=(n, 3)), axis=0)
    pump(d, [[b"A", encode_frames("s", i, np.array([i * DT]), X[i:i + 1])] for i in range(n)])
    assert stage(d, "recv") == n + 1 and stage(d, "decode") == n + 1       # the open is received and decoded too
    assert stage(d, "admit") == n                                           # frames messages admitted
    assert stage(d, "engine") == n // 4 and stage(d, "events") == n // 4    # one in 4 completes an analysis frame
    published = len(d.pub_raw.sent) - opened
    assert published >= n // 4                                              # an update per analysis frame (+ events)
    assert stage(d, "encode") == published                                 # the frames' publications
    assert stage(d, "publish") == len(d.pub_raw.sent)                      # everything sent, the open's too
    acks = [f for f in d.ingest_raw.sent if decode(f[1], REPLY).TYPE == "ack"]
    assert stage(d, "ack") == len(acks) >= 1
    for name in STAGES:
        assert stage(d, name, "seconds") > 0.0, name
    assert d.metrics.frames_in.value == n and d.sessions["s"].next_counter == n
    d.pool.close()


def test_only_the_block_filling_messages_take_the_lean_path():
    session_calls = []
    real = StreamSession.admit_into_block

    def spy(self, msg):
        took = real(self, msg)
        session_calls.append(took)
        return took
    d = make_pipeline()
    pump(d, [[b"A", encode(Open("s", 3, DT))]])
    X = np.random.default_rng(1).normal(size=(12, 3))
    with mock.patch.object(StreamSession, "admit_into_block", spy):
        pump(d, [[b"A", encode_frames("s", i, np.array([i * DT]), X[i:i + 1])] for i in range(12)])
    # the frames at counters 3, 7, 11 complete blocks: refused by the lean path, taken by admit
    assert session_calls == [True, True, True, False] * 3
    d.pool.close()


def _messages(rng, n_streams=4, steps=70):
    """Opens, interleaved frames of several decimated streams (one frame or several per message, NaN rows, a
    duplicate, a gap, decreasing timestamps, wrong widths), heartbeats, closes, a frame after the close."""
    msgs = []
    for k in range(n_streams):
        msgs.append([b"A" if k % 2 else b"B", encode(Open(f"s{k}", 3, DT, lag=5, max_hypotheses=16, order=k % 3))])
    counters = [0] * n_streams
    for step in range(steps):
        for k in rng.permutation(n_streams):
            peer = b"A" if k % 2 else b"B"
            n = 1 if rng.random() < 0.7 else int(rng.integers(2, 7))
            X = rng.normal(size=(n, 3)) + (step // 20)
            if step in (17, 18) and k == 1:
                X[0, 1] = np.nan
            ts = (counters[k] + np.arange(n)) * DT
            if step == 29 and k == 0:
                ts = ts - 1.0                                                  # timestamps backwards: refused
                msgs.append([peer, encode_frames(f"s{k}", counters[k], ts, X)])
                continue
            msgs.append([peer, encode_frames(f"s{k}", counters[k], ts, X)])
            if step == 23 and k == 2:
                msgs.append([peer, encode_frames(f"s{k}", counters[k], ts, X)])      # duplicate
            if step == 31 and k == 3:
                msgs.append([peer, encode_frames(f"s{k}", counters[k], ts, rng.normal(size=(n, 4)))])  # dims
            counters[k] += n
            if step == 40 and k == 3:
                counters[k] += 3                                                       # a gap
        if step == 30:
            msgs.append([b"A", encode(Heartbeat("s1"))])
    for k in range(n_streams):
        msgs.append([b"A" if k % 2 else b"B", encode(Close(f"s{k}"))])
    msgs.append([b"A", encode_frames("s0", 999, np.zeros(1), np.zeros((1, 3)))])        # after close
    return msgs


def _run(messages, lean: bool, one_at_a_time: bool, workers: int = 1):
    patches = [mock.patch("actseg.service.stream.session.new_incarnation", itertools.count(1).__next__)]
    if not lean:
        patches.append(mock.patch.object(StreamSession, "admit_into_block", lambda self, msg: False))
    with patches[0], (patches[1] if len(patches) > 1 else mock.MagicMock()):
        d = make_pipeline(workers)
        chunks = [[m] for m in messages] if one_at_a_time else [messages]
        for chunk in chunks:
            pump(d, chunk)
        d.pool.close()
    replies = [(f[0], f[1]) for f in d.ingest_raw.sent if decode(f[1], REPLY).TYPE != "ack"]
    return replies, list(d.pub_raw.sent), d.metrics.frames_in.value


@pytest.mark.parametrize("one_at_a_time,workers", [(True, 1), (False, 2)])
def test_the_lean_path_publishes_and_replies_exactly_what_the_general_path_does(one_at_a_time, workers):
    messages = _messages(np.random.default_rng(5))
    general = _run(messages, lean=False, one_at_a_time=True)
    lean = _run(messages, lean=True, one_at_a_time=one_at_a_time, workers=workers)
    assert len(general[1]) > 150 and any(b"boundary" in p for _t, p in general[1])
    codes = {decode(r, REPLY).code for _p, r in general[0] if decode(r, REPLY).TYPE == "error"}
    assert len(codes) >= 4                       # timestamps, duplicate, dims, unknown stream: compared too
    assert lean[0] == general[0]
    assert lean[1] == general[1]
    assert lean[2] == general[2]


def test_process_takes_the_lean_path_with_the_same_output():
    from actseg.protocol import Frames
    from actseg.protocol.messages import Open as OpenMsg
    from actseg.service.stream.settings import resolve_settings
    cfg = config_from_dict(CONFIG)
    settings = resolve_settings(OpenMsg("s", 3, DT).settings(), cfg.model, cfg.limits)
    rng = np.random.default_rng(2)
    X = np.cumsum(rng.normal(scale=0.2, size=(240, 3)), axis=0)
    X[50, 0] = np.nan
    msgs = [Frames("s", i, np.array([i * DT]), X[i:i + 1]) for i in range(240)]

    def run(lean):
        with mock.patch("actseg.service.stream.session.new_incarnation", lambda: 7):
            ses = StreamSession("s", settings, cfg.limits)
        out = []
        if lean:
            for m in msgs:
                out.extend(ses.process(m).published)
        else:
            with mock.patch.object(StreamSession, "admit_into_block", lambda self, msg: False):
                for m in msgs:
                    out.extend(ses.process(m).published)
        out.extend(ses.close())
        return [encode(m, validate=False) for m in out], ses.get_state()

    lean_out, lean_state = run(True)
    general_out, general_state = run(False)
    assert len(lean_out) > 60 and lean_out == general_out
    assert lean_state.keys() == general_state.keys()
    for key in lean_state:
        a, b = lean_state[key], general_state[key]
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
        else:
            assert a == b, key


def test_one_ack_per_rig_and_stream_per_drain_names_the_highest_counter():
    d = make_pipeline()
    pump(d, [[b"A", encode(Open("s", 3, DT))], [b"B", encode(Open("t", 3, DT))]])
    d.ingest_raw.sent.clear()
    X = np.random.default_rng(4).normal(size=(10, 3))
    msgs = []
    for i in range(10):      # 10 frames each for two streams of two rigs, in one drain (fewer than BATCH_MAX)
        msgs.append([b"A", encode_frames("s", i, np.array([i * DT]), X[i:i + 1])])
        msgs.append([b"B", encode_frames("t", i, np.array([i * DT]), X[i:i + 1])])
    d.ingest_raw.inbox.extend(msgs)
    assert d.drain(d.ingest_raw) == 20 and not d.backlog
    acks = [(f[0], decode(f[1], REPLY)) for f in d.ingest_raw.sent]
    assert [(peer, a.TYPE, a.stream, a.counter, a.durable) for peer, a in acks] == [
        (b"A", "ack", "s", 9, False), (b"B", "ack", "t", 9, False)]
    assert stage(d, "ack") == 2
    d.pool.close()
