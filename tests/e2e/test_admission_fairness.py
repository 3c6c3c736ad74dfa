"""Control requests cost the streams bounded time: with a real daemon serving 256 streams, a client that loops on
`list_streams` (many requests in flight) must not move an honest stream's update latency.

Each list_streams reply summarises every stream; a daemon that answers a queue of them in one go holds its event
loop for as long, and the honest stream's frames wait behind it. The bound asserted (p99 under 150 ms while the
loop runs) is far above what a loaded 2-core machine adds to a daemon that works in slices, and far below what
one without slices shows.
"""
import threading
import time

import numpy as np
import zmq

from actseg.client.daemon_process import DaemonProcess
from actseg.client.rig import RigPublisher
from actseg.client.subscriber import Subscriber
from actseg.protocol import ListStreamsRequest, Update, encode

DT = 1 / 120
CFG = {"model": {"order": 3, "noise_sd": 0.05, "coef_var": 160.0, "hazard": 1 / 120, "lag": 5,
                 "analysis_fps": 0.0, "calibrate": "never", "max_hypotheses": 16},
       "limits": {"stream_idle_timeout": 0.0}, "heartbeat": {"interval": 0.2}}


def _latencies(rig, sub, start: int, n: int) -> np.ndarray:
    """Send frames start..start+n-1 of the honest stream one per 10 ms; seconds from each send to its update."""
    sent, got = {}, {}
    X = np.random.default_rng(start).normal(scale=0.01, size=(n, 2))
    for i in range(n):
        sent[start + i] = time.perf_counter()
        rig.send("honest", X[i], ts=(start + i) * DT)
        deadline = time.perf_counter() + 0.010
        while True:
            m = sub.recv(timeout=max(0.0, deadline - time.perf_counter()))
            if isinstance(m, Update) and m.stream == "honest":
                got.setdefault(m.frame, time.perf_counter())
            if time.perf_counter() >= deadline:
                break
    end = time.perf_counter() + 10
    while len(got) < n and time.perf_counter() < end:
        m = sub.recv(timeout=0.5)
        if isinstance(m, Update) and m.stream == "honest":
            got.setdefault(m.frame, time.perf_counter())
    return np.array([got[f] - sent[f] for f in sent if f in got]), len(got)


def _loop_list_streams(endpoint: str, stop: threading.Event, counts: list) -> None:
    ctx = zmq.Context()
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    request = [b"", encode(ListStreamsRequest())]
    in_flight = 0
    while not stop.is_set():
        while in_flight < 64:
            sock.send_multipart(request)
            in_flight += 1
        if sock.poll(100):
            while sock.poll(0):
                sock.recv_multipart()
                in_flight -= 1
                counts[0] += 1
    sock.close()
    ctx.term()


def test_a_client_looping_list_streams_does_not_move_an_honest_streams_latency():
    with DaemonProcess(CFG) as d, RigPublisher(d.ingest, timeout=30) as rig, \
            Subscriber(d.publish, ["honest"], control=d.control) as sub:
        for i in range(255):
            rig.open(f"idle-{i:03d}", 2, DT)
        rig.open("honest", 2, DT)
        assert sub.wait_ready(10)
        base, n_base = _latencies(rig, sub, 0, 200)
        stop, counts = threading.Event(), [0]
        loop = threading.Thread(target=_loop_list_streams, args=(d.control, stop, counts), daemon=True)
        loop.start()
        try:
            time.sleep(0.5)
            loaded, n_loaded = _latencies(rig, sub, 200, 300)
        finally:
            stop.set()
            loop.join(10)
        assert n_base == 200 and n_loaded == 300
        assert counts[0] > 100, "the list_streams loop was not served"
        p99_base, p99 = np.percentile(base, 99), np.percentile(loaded, 99)
        assert p99 < 0.150, f"p99 {p99 * 1e3:.0f} ms while list_streams loops (alone: {p99_base * 1e3:.0f} ms)"
