"""`actseg bridge lsl` with real processes on this machine only.

LSL outlet (this process) -> bridge subprocess -> `actseg serve` subprocess -> subscriber here, and
daemon -> bridge --publish-lsl -> LSL inlets here; the numbers must equal the daemon's own pipeline run
in-process on the same samples. Lab Streaming Layer is confined to the machine by LSLAPICFG (IPv4 only,
ResolveScope = machine, KnownPeers = {127.0.0.1}), set before pylsl is imported here and inherited by every
subprocess.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import threading
import time

import numpy as np
import pytest

from tests.helpers import CLI, DATA

LSL_CFG = DATA / "lsl" / "lsl_api.cfg"
os.environ["LSLAPICFG"] = str(LSL_CFG)          # before pylsl is imported, here and in the subprocesses
pylsl = pytest.importorskip("pylsl")

from actseg.client.bridges.lsl_channels import LslMappingError, RunningUnwrap, map_stream  # noqa: E402
from actseg.client.bridges.lsl_outbound import FrameClock  # noqa: E402
from actseg.client.demo import DEMO_DATA  # noqa: E402
from actseg.client.local_replay import replay_local  # noqa: E402
from actseg.client.readers import load_recording  # noqa: E402
from actseg.client.replay_input import ReplayInput  # noqa: E402
from actseg.client.rig import RigPublisher  # noqa: E402
from actseg.client.subscriber import Subscriber  # noqa: E402
from actseg.client.boundary_events import standing
from actseg.protocol import Boundary, StreamClosed, StreamOpened, Update  # noqa: E402

LAG = 10
MODEL = {"order": 3, "noise_sd": None, "coef_var": None, "nu": None, "hazard": None, "lag": LAG,
         "max_hypotheses": None, "decimation": 1}
UNIQUE = f"{os.getpid()}-{int(time.time() * 1000) % 100000}"   # LSL names no other run on this machine uses


@pytest.fixture(scope="module")
def arms():
    """4 s of real shoulder and elbow angles (CMU 86_01, shipped in the package beside the demo's trial) with a clear
    boundary at frame 154."""
    rec = load_recording(DEMO_DATA / "86_01_arms.npz")     # the README's example recording (CMU 86_01 arms)
    return rec.X[:480], rec.dt, list(rec.channels)


DAEMON = {"metrics": False, "env": {"LSLAPICFG": str(LSL_CFG)}}     # the conftest's daemon fixture


class Bridge:
    """`actseg bridge lsl ...` as a subprocess, its stderr collected line by line."""

    def __init__(self, args):
        env = dict(os.environ, LSLAPICFG=str(LSL_CFG), OMP_NUM_THREADS="1")
        self.proc = subprocess.Popen([*CLI, "bridge", "lsl", *args], env=env, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self):
        for line in self.proc.stderr:
            self.lines.append(line.rstrip("\n"))

    def text(self) -> str:
        return "\n".join(self.lines)

    def wait_line(self, needle: str, timeout: float = 30.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if needle in line:
                    return line
            if self.proc.poll() is not None:
                time.sleep(0.1)
                break
            time.sleep(0.02)
        raise AssertionError(f"bridge never said {needle!r}:\n{self.text()}")

    def finish(self, timeout: float = 20.0) -> int:
        try:
            return self.proc.wait(timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def local_messages(X, dt, channels, ts, stream):
    """What the daemon publishes for these frames (its StreamSession, run in-process)."""
    T = X.shape[0]
    inp = ReplayInput(np.ascontiguousarray(X), dt, channels, np.arange(T, dtype=np.int64), np.asarray(ts),
                      "test")
    msgs = list(replay_local(inp, stream, MODEL, batch=T))
    q = np.concatenate([m.p for m in msgs if isinstance(m, Update)])
    events = [m for m in msgs if isinstance(m, Boundary)]
    return q, events


def collect(sub, stream, until, timeout=30.0):
    msgs = []
    deadline = time.monotonic() + timeout
    while not until(msgs):
        assert time.monotonic() < deadline, f"timed out with {len(msgs)} messages"
        msg = sub.recv(timeout=0.1)
        if msg is not None and getattr(msg, "stream", None) == stream:
            msgs.append(msg)
    return msgs


def frames_published(msgs):
    """Input frames whose analysis frames are published (a stream's last, partial block comes at its close)."""
    return sum(m.p.shape[0] * m.step for m in msgs if isinstance(m, Update))


# ---------------------------------------------------------------------------------------------------- mapping
def _info(name="m", count=3, srate=120.0, fmt=None, labels=None, units=None):
    info = pylsl.StreamInfo(name, "Mocap", count, srate, pylsl.cf_double64 if fmt is None else fmt, "sid")
    if labels is not None:
        chans = info.desc().append_child("channels")
        for i, label in enumerate(labels):
            c = chans.append_child("channel")
            c.append_child_value("label", label)
            if units is not None:
                c.append_child_value("unit", units[i])
    return info


def test_mapping_names_units_rate_and_selection(arms):
    _X, _dt, names = arms
    m = map_stream(_info(count=8, labels=names, units=["degrees"] * 4 + ["rad"] * 4))
    assert m.channels == names and m.dt == pytest.approx(1 / 120) and m.generic_reason is None
    x = np.arange(8.0)[None, :]
    assert m.apply(x)[0, :4].tolist() == (x[0, :4] * (math.pi / 180.0)).tolist()
    assert m.apply(x)[0, 4:].tolist() == x[0, 4:].tolist()
    left = map_stream(_info(count=8, labels=names), channels="lhumerus,lradius")
    assert left.channels == names[4:] and left.keep.tolist() == [4, 5, 6, 7]
    assert map_stream(_info(count=8, labels=names), channels="elbows").channels == ["rradius.rx", "lradius.rx"]

    generic = map_stream(_info(count=3))
    assert generic.channels == ["ch0", "ch1", "ch2"] and "no <channels>" in generic.generic_reason
    dup = map_stream(_info(count=2, labels=["a", "a"]))
    assert dup.channels == ["ch0", "ch1"] and "unique" in dup.generic_reason
    short = map_stream(_info(count=3, labels=["a", "b"]))
    assert short.channels == ["ch0", "ch1", "ch2"] and "labels 2 channels" in short.generic_reason

    with pytest.raises(LslMappingError, match="irregular rate"):
        map_stream(_info(srate=pylsl.IRREGULAR_RATE))
    assert map_stream(_info(srate=pylsl.IRREGULAR_RATE), fps=50).dt == pytest.approx(0.02)
    with pytest.raises(LslMappingError, match="string"):
        map_stream(_info(fmt=pylsl.cf_string))


def test_running_unwrap_equals_np_unwrap_across_chunks():
    rng = np.random.default_rng(3)
    raw = np.angle(np.exp(1j * np.cumsum(rng.normal(0, 0.4, size=(500, 3)), axis=0)))   # wrapped to (-pi, pi]
    u = RunningUnwrap(3)
    out = np.vstack([u(raw[i:i + 37]) for i in range(0, 500, 37)])
    np.testing.assert_allclose(out, np.unwrap(raw, axis=0), atol=1e-12)
    assert np.abs(np.diff(out, axis=0)).max() < math.pi


def test_frame_clock_known_times_and_extrapolation():
    c = FrameClock(dt=0.01)
    c.observe(5, np.array([1.0, 1.011, np.nan, 1.03]))
    assert c.time_of([5, 6, 8], 0.0).tolist() == [1.0, 1.011, 1.03]
    assert c.time_of([7, 10], 0.0) == pytest.approx([1.03 - 0.01, 1.03 + 0.02])   # from the newest known frame


# ------------------------------------------------------------------------------------------ LSL -> daemon
def test_lsl_outlet_through_bridge_and_daemon_equals_local_engine(daemon, arms):
    X, dt, names = arms
    T = X.shape[0]
    deg = X * (180.0 / math.pi)                     # the rig publishes degrees and says so in its metadata
    name, stream = f"actseg-test-capture-{UNIQUE}", "lsl-capture"
    info = _info(name, count=8, srate=1 / dt, labels=names, units=["degrees"] * 8)
    outlet = pylsl.StreamOutlet(info)
    with Subscriber(daemon.publish, [stream]) as sub, \
            Bridge(["--name", name, "--to", daemon.ingest, "--stream", stream, "--order", "3", "--lag", str(LAG),
                    "--decimation", "1", "--resolve-timeout", "20"]) as bridge:
        assert sub.wait_ready(10)
        bridge.wait_line("forwarding")
        assert "8 channels in degrees are sent in radians" in bridge.text()
        assert outlet.wait_for_consumers(10)
        t0 = pylsl.local_clock()
        ts = t0 + np.arange(T) * dt
        for i in range(0, T, 12):                   # 12-sample chunks, a little faster than real time
            outlet.push_chunk(deg[i:i + 12], ts[i:i + 12].tolist())
            time.sleep(0.004)
        msgs = collect(sub, stream, lambda ms: frames_published(ms) >= T)
        del outlet                                  # the capture ends: the bridge closes the stream
        msgs += collect(sub, stream, lambda ms: any(isinstance(m, StreamClosed) for m in ms))
        assert bridge.finish() == 0, bridge.text()
    assert "was lost; closing stream" in bridge.text()
    assert f"forwarded {T} frames" in bridge.text() and f"absorbed {T}" in bridge.text()

    opened = next(m for m in msgs if isinstance(m, StreamOpened))
    assert opened.channels == names and opened.dt == pytest.approx(dt) and opened.lag == LAG
    updates = [m for m in msgs if isinstance(m, Update)]
    assert [u.frame for u in updates] == list(np.cumsum([0] + [u.p.shape[0] for u in updates[:-1]]))
    got_q = np.concatenate([u.p for u in updates])
    got_ts = np.concatenate([u.ts for u in updates])
    # the frames' times: the LSL timestamps plus the time correction (same machine: microseconds), in order
    offset = got_ts - ts
    assert np.abs(offset).max() < 1e-3 and (np.diff(got_ts) >= 0).all()

    want_q, want_events = local_messages(deg * (math.pi / 180.0), dt, names, got_ts, stream)
    assert got_q.shape == (T,)
    np.testing.assert_array_equal(got_q, want_q)
    got_events = [m for m in msgs if isinstance(m, Boundary)]
    assert [(e.id, e.frame, e.revision) for e in got_events] == [(e.id, e.frame, e.revision) for e in want_events]
    assert [e.p for e in got_events] == pytest.approx([e.p for e in want_events], rel=1e-12)
    assert [e.frame for e in standing(got_events)] == [e.frame for e in standing(want_events)]
    assert 154 in [e.frame for e in standing(got_events)]


# ------------------------------------------------------------------------------------------ daemon -> LSL
def _pull_all(inlet, until, timeout=20.0):
    """Samples and stamps from an inlet until `until(n)` holds or the outlet goes away."""
    values, stamps = [], []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not until(len(stamps)):
        try:
            chunk, ts = inlet.pull_chunk(timeout=0.1)
        except pylsl.util.LostError:
            break
        values += chunk
        stamps += ts
    return values, stamps


def test_publish_lsl_pushes_probabilities_and_events_into_lsl(daemon, arms):
    X, dt, names = arms
    T = X.shape[0]
    stream = f"lsl-results-{UNIQUE}"
    with Bridge(["--publish-lsl", "--from", daemon.publish, "--control", daemon.control, "--stream", stream,
                 "--until-closed"]) as bridge, RigPublisher(daemon.ingest) as rig:
        bridge.wait_line("publishing stream")
        rig.open(stream, 8, dt, names, order=3, lag=LAG, decimation=1)   # stream_opened: the bridge makes its outlets
        found = {}
        for suffix in ("boundary-prob", "boundaries"):
            hits = pylsl.resolve_byprop("name", f"{stream}-{suffix}", 1, 20.0)
            assert hits, bridge.text()
            found[suffix] = pylsl.StreamInlet(hits[0], recover=False)
        q_in, ev_in = found["boundary-prob"], found["boundaries"]
        q_info = q_in.info(5.0)
        assert q_info.channel_count() == 1 and q_info.nominal_srate() == pytest.approx(1 / dt)
        assert q_info.desc().child("channels").child("channel").child_value("label") == f"q_t({LAG})"
        assert ev_in.info(5.0).type() == "Markers"
        q_in.open_stream(5.0)
        ev_in.open_stream(5.0)

        t0 = pylsl.local_clock()
        ts = t0 + np.arange(T) * dt                            # LSL clock readings: results are stamped with them
        for i in range(0, T, 30):
            rig.send_batch(stream, X[i:i + 30], ts[i:i + 30])
        q_values, q_stamps = _pull_all(q_in, lambda n: n >= T - LAG)
        rig.close_stream(stream)                               # final events, stream_closed: the bridge exits
        markers, marker_stamps = _pull_all(ev_in, lambda n: False, timeout=10.0)
        assert bridge.finish() == 0, bridge.text()
    assert "stamping results with the stream times" in bridge.text()

    want_q, want_events = local_messages(X, dt, names, ts, stream)
    # sample for frame b = q_{b+D}(D), stamped with frame b's own timestamp, exactly
    assert len(q_values) == T - LAG
    np.testing.assert_array_equal(np.array(q_values)[:, 0], want_q[LAG:])
    assert q_stamps == ts[:T - LAG].tolist()

    events = [json.loads(v[0]) for v in markers]
    boundaries = [(e, s) for e, s in zip(events, marker_stamps) if e["type"] == "boundary"]
    assert [(e["id"], e["frame"]) for e, _s in boundaries] == [(b.id, b.frame) for b in want_events]
    assert [e["p"] for e, _s in boundaries] == pytest.approx([b.p for b in want_events], rel=1e-12)
    assert [e["frame"] for e in standing([e for e, _s in boundaries])] == [e.frame for e in standing(want_events)]
    assert 154 in [e.frame for e in standing(want_events)]
    for e, stamp in boundaries:
        assert stamp == ts[e["frame"]] and e["stream"] == stream and e["id"].startswith(f"{stream}:e")
        assert e["time"] == pytest.approx(e["frame"] * dt)
    assert {k: v for k, v in events[-1].items() if k != "incarnation"} == {"type": "stream_closed", "stream": stream,
                                                                          "frames": T, "reason": "close"}
    assert {e.get("incarnation") for e in events} == {events[-1]["incarnation"]}      # one opening of the stream


# ------------------------------------------------------------------------------- both ways, one bridge
def test_one_bridge_both_ways_and_sigterm_closes_cleanly(daemon, arms):
    """The lab setup: capture outlet -> bridge -> daemon -> the same bridge -> result outlets next to the
    capture, results stamped with the capture's own (time-corrected) timestamps; SIGTERM ends it cleanly."""
    import signal

    X, dt, names = arms
    T = X.shape[0]
    name = f"actseg-test-both-{UNIQUE}"
    outlet = pylsl.StreamOutlet(_info(name, count=8, srate=1 / dt, labels=names))
    with Bridge(["--name", name, "--to", daemon.ingest, "--publish-lsl", "--from", daemon.publish,
                 "--lsl-prefix", name, "--lag", str(LAG), "--order", "3", "--decimation", "1",
                 "--lsl-config", str(LSL_CFG)]) as bridge:
        bridge.wait_line("publishing stream")
        inlets = {}
        for suffix in ("boundary-prob", "boundaries"):
            hits = pylsl.resolve_byprop("name", f"{name}-{suffix}", 1, 20.0)
            assert hits, bridge.text()
            inlets[suffix] = pylsl.StreamInlet(hits[0], recover=False)
            inlets[suffix].open_stream(5.0)
        assert outlet.wait_for_consumers(10)
        ts = pylsl.local_clock() + np.arange(T) * dt
        for i in range(0, T, 24):
            outlet.push_chunk(X[i:i + 24], ts[i:i + 24].tolist())
            time.sleep(0.005)
        q_values, q_stamps = _pull_all(inlets["boundary-prob"], lambda n: n >= T - LAG)
        bridge.proc.send_signal(signal.SIGTERM)
        markers, marker_stamps = _pull_all(inlets["boundaries"], lambda n: False, timeout=10.0)
        assert bridge.finish() == 0, bridge.text()
    assert "SIGTERM: stopping" in bridge.text() and f"absorbed {T} in stream {name}" in bridge.text()

    want_q, want_events = local_messages(X, dt, names, ts, name)
    np.testing.assert_array_equal(np.array(q_values)[:, 0], want_q[LAG:])
    assert np.abs(np.array(q_stamps) - ts[:T - LAG]).max() < 1e-3     # capture time + time correction
    events = [(json.loads(v[0]), s) for v, s in zip(markers, marker_stamps)]
    boundaries = [(e, s) for e, s in events if e["type"] == "boundary"]
    assert [(e["id"], e["frame"]) for e, _s in boundaries] == [(b.id, b.frame) for b in want_events]
    assert [e["frame"] for e in standing([e for e, _s in boundaries])] == [e.frame for e in standing(want_events)]
    assert 154 in [e.frame for e in standing(want_events)]
    assert all(abs(s - ts[e["frame"]]) < 1e-3 for e, s in boundaries)
    assert events[-1][0]["type"] == "stream_closed" and events[-1][0]["frames"] == T


def test_cli_refuses_incomplete_arguments(capsys, tmp_path):
    from actseg.client.bridges.lsl_setup import LslUnavailable, import_pylsl
    from actseg.client.cli.main import main

    assert main(["bridge", "lsl"]) == 2
    assert "--name NAME" in capsys.readouterr().err
    assert main(["bridge", "lsl", "--name", "x"]) == 2
    assert "--to ENDPOINT" in capsys.readouterr().err
    assert main(["bridge", "lsl", "--publish-lsl"]) == 2
    assert "--stream ID" in capsys.readouterr().err
    assert main(["bridge", "lsl", "--publish-lsl", "--stream", "no:colons"]) == 2
    with pytest.raises(LslUnavailable, match="no such file"):
        import_pylsl(tmp_path / "missing.cfg")
    assert os.environ["LSLAPICFG"] == str(LSL_CFG)      # an existing configuration is left alone
    assert import_pylsl() is pylsl and os.environ["LSLAPICFG"] == str(LSL_CFG)
