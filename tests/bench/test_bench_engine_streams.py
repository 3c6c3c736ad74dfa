"""bench/bench_engine_streams.py in a tiny mode: both paths run every step they time, the numbers are measured
(positive, finite), and the table names the CPU and the state per stream the settings give."""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "bench"
sys.path.insert(0, str(BENCH))
import bench_engine_streams  # noqa: E402  bench/bench_engine_streams.py
from machine import cpu_model  # noqa: E402


def test_the_tiny_run_prints_measured_numbers_and_the_state_per_stream(tmp_path, capsys):
    out = tmp_path / "es"
    assert bench_engine_streams.main(["--streams", "1,3", "--steps", "24", "--repeats", "1", "--batch", "4",
                                      "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert cpu_model() in text
    rows = json.loads(out.with_suffix(".json").read_text())["rows"]
    assert [r["streams"] for r in rows] == [1, 3]
    for r in rows:
        assert r["lane"] > 0 and r["run_finite"] > 0 and math.isfinite(r["lane"] + r["run_finite"])
        # 30 angles, order 3, R 192 (slots rounded to 4): the packed L D L^T is most of it, 0.9 MiB
        assert 0.85 * 2**20 < r["state_bytes"] < 1.0 * 2**20
    assert "| 3 | 0.92 | 2.8 |" in text
