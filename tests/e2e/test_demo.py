"""`actseg demo` end to end: a real daemon subprocess, the bundled CMU recording, the PNG, clean shutdown."""
from __future__ import annotations

import os
import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from actseg.client.demo import DEMO_RECORDING, DEMO_STREAM

BOUNDARY_LINE = re.compile(r"^\s+(\d+\.\d\d) s  \(frame (\d+), p = (\d\.\d\d)\)$", re.M)


def _actseg() -> list[str]:
    script = Path(sys.executable).with_name("actseg")
    return [str(script)] if script.exists() else [sys.executable, "-m", "actseg.client.cli"]


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG signature"
    assert data[12:16] == b"IHDR"
    assert data[-8:-4] == b"IEND", "PNG is truncated"
    return struct.unpack(">II", data[16:24])


def test_bundled_recording_is_the_cmu_arms_excerpt():
    from actseg.client.readers import load_recording

    rec = load_recording(DEMO_RECORDING)
    assert rec.channels == ["rhumerus.rx", "rhumerus.ry", "rhumerus.rz", "rradius.rx",
                            "lhumerus.rx", "lhumerus.ry", "lhumerus.rz", "lradius.rx"]
    assert rec.dt == pytest.approx(1 / 120)
    assert 20.0 <= rec.duration <= 40.0
    assert np.isfinite(rec.X).all() and np.abs(rec.X).max() < 2 * np.pi   # radians, not degrees
    readme = (DEMO_RECORDING.parent / "README.md").read_text()
    assert "The data used in this project was obtained from mocap.cs.cmu.edu. The database was created with " \
           "funding from\nNSF EIA-0196217." in readme
    assert DEMO_RECORDING.stat().st_size < 200_000
    assert "labels" in readme and (DEMO_RECORDING.parent / "LICENSE_labels.md").exists()


def test_bundled_recording_is_a_labelled_development_trial():
    from actseg.client.demo import demo_labels
    from actseg.client.readers import load_recording

    rec = load_recording(DEMO_RECORDING)
    labels = demo_labels()
    # the mocap6 labels of the whole trial: one per 12 frames, covering every frame of the recording
    assert labels.labels.size == rec.X.shape[0] // 12 + 1
    assert labels.boundary_times.tolist() == pytest.approx([3.3, 8.2, 11.6, 13.4, 17.1, 22.7])


def test_demo_runs_end_to_end_and_draws_the_png(tmp_path):
    out = tmp_path / "sub" / "x.png"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(_actseg() + ["demo", "--speed", "max", "--out", str(out)], capture_output=True,
                          text=True, timeout=180, env=env, cwd=tmp_path)
    text = proc.stdout + proc.stderr
    assert proc.returncode == 0, text

    # the picture: a complete PNG of a sensible size
    width, height = _png_size(out)
    assert width >= 1000 and height >= 600
    assert out.stat().st_size > 30_000
    assert f"picture: {out.resolve()}" in proc.stdout

    # the boundaries it prints, in seconds, are the ones the same pipeline gives in-process
    printed = [(float(t), int(f), float(p)) for t, f, p in BOUNDARY_LINE.findall(proc.stdout)]
    m = re.search(r"^(\d+) boundaries detected", proc.stdout, re.M)
    assert m and int(m.group(1)) == len(printed) >= 3, proc.stdout
    from actseg.client.local_replay import replay_local
    from actseg.client.replay_input import load_replay_input
    from actseg.client.boundary_events import standing
    from actseg.protocol import Boundary

    inp = load_replay_input(DEMO_RECORDING)
    settings = {}                          # the daemon's defaults: the preset, then self-calibrated
    local = standing([m for m in replay_local(inp, DEMO_STREAM, settings, batch=240) if isinstance(m, Boundary)])
    assert [f for _t, f, _p in printed] == [b.frame for b in local]
    for (t, f, p), b in zip(printed, local):
        assert t == pytest.approx(f * inp.dt, abs=0.006) and p == pytest.approx(b.p, abs=0.006)
    assert all(f"boundary at {t:6.2f} s (frame {f}," in proc.stdout for t, f, _p in printed)   # live lines too

    # not a terminal: plain progress lines; the daemon was stopped and reaped
    assert re.search(r"replayed\s+25\.1 s of 25\.1 s \(3017/3017 frames\)", proc.stdout)
    # the human label changes and how many of them the events found, in the same time base
    assert "6 human label changes (mocap6 action labels): 3.3 s (knee raises)" in proc.stdout
    from actseg.service.evaluation.matching import match_boundaries
    hits = match_boundaries([b.time for b in local], [3.3, 8.2, 11.6, 13.4, 17.1, 22.7], window=0.25).hits
    assert f"{hits} of 6 label changes have an event within 0.25 s" in proc.stdout
    m = re.search(r"daemon \(pid (\d+)\) stopped with SIGTERM, exit status 0", proc.stdout)
    assert m, proc.stdout
    with pytest.raises(ProcessLookupError):
        os.kill(int(m.group(1)), 0)
