"""File descriptors under a flood of half-open connections, with a real daemon whose descriptor limit is low
(RLIMIT_NOFILE 256, soft and hard, set in the child).

400 TCP connections to the ingest port each send 10 of the 64 greeting bytes and stay silent. Each one held by
libzmq costs a descriptor (two if the socket monitor kept a duplicate of every connection); past the limit libzmq's
accept loop spins on EMFILE and the next file the daemon opens (a recording, at `open` with a record dir) fails.
The daemon must cap its connections, answer the `open` of a rig connected before the flood, take its frames and
not burn a core while the half-open connections sit there (new connections are shed while the cap is full).
"""
import os
import resource
import socket
import time

import numpy as np

from actseg.client.control import ControlClient
from actseg.client.daemon_process import DaemonProcess
from actseg.client.rig import RigPublisher

NOFILE = 256
HALF_OPEN = 400


def _limit_descriptors():
    resource.setrlimit(resource.RLIMIT_NOFILE, (NOFILE, NOFILE))


def _cpu_seconds(pid: int) -> float:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_half_open_connections_do_not_exhaust_descriptors(tmp_path):
    cfg = {"record_dir": str(tmp_path / "rec"),
           "model": {"order": 3, "noise_sd": 0.05, "coef_var": 160.0, "hazard": 1 / 120, "lag": 10,
                     "analysis_fps": 0.0, "calibrate": "never"},
           "limits": {"stream_idle_timeout": 0.0}}
    conns = []
    with DaemonProcess(cfg, preexec=_limit_descriptors) as d, RigPublisher(d.ingest, timeout=20) as rig:
        host, port = d.ingest[len("tcp://"):].rsplit(":", 1)
        rig.open("before", 3, 1 / 120)     # the rig's connection is up (and handshaken) before the flood
        try:
            for _ in range(HALF_OPEN):
                c = socket.create_connection((host, int(port)), timeout=5)
                c.send(b"\xff" + b"\x00" * 8 + b"\x7f")      # the first 10 bytes of a ZMTP greeting
                conns.append(c)
            time.sleep(2.0)                                   # the daemon has accepted what it will
            assert d.proc.poll() is None, "the daemon died:\n" + "\n".join(d.lines[-20:])
            fds = len(os.listdir(f"/proc/{d.pid}/fd"))
            assert fds < NOFILE - 16, f"{fds} descriptors open of {NOFILE}"
            cpu0, t0 = _cpu_seconds(d.pid), time.monotonic()
            time.sleep(2.0)
            busy = (_cpu_seconds(d.pid) - cpu0) / (time.monotonic() - t0)
            assert busy < 0.5, f"the daemon uses {busy:.0%} of a core with only half-open connections"
            # the rig (connected before the flood) opens a recorded stream and is served
            opened = rig.open("rec", 3, 1 / 120)
            assert not opened.resumed
            rig.send_batch("rec", np.zeros((50, 3)), ts=np.arange(50) / 120)
            rig.flush("rec", 20)
            assert d.metric("actseg_connections_shed_total", 'socket="ingest"') > 0
        finally:
            for c in conns:
                c.close()
        with ControlClient(d.control, timeout=20) as ctl:     # a new connection is served again
            assert ctl.status().streams == 2
        assert d.proc.poll() is None
