"""`actseg eval` end to end on small files: segment JSON, online JSONL, CSV; labels, CSV, key presses."""
import json

import numpy as np
import pytest

from actseg.client.cli.main import main
from actseg.service.evaluation import load_machine, poisson_at_fp, simulate_keypresses


def _segment_json(path, T=1200, dt=1 / 120, map_b=(120, 250, 600), samples=None):
    prob = np.zeros(T)
    prob[list(map_b)] = 0.9
    obj = {"T": T, "dt": dt, "boundary_prob": prob.tolist(), "map_boundaries": list(map_b),
           "log_evidence": -1.0, "posterior_M": [0.0, 0.0, 0.0, 1.0]}
    if samples is not None:
        obj["samples"] = samples
    path.write_text(json.dumps(obj))
    return path


def test_eval_segment_json_against_csv(tmp_path, capsys):
    seg = _segment_json(tmp_path / "seg.json", samples=[[120, 250, 600], [120, 600], [0, 130, 900]])
    human = tmp_path / "human.csv"
    human.write_text("time\n1.1\n2.0\n7.5\n")
    out = tmp_path / "ev.json"
    assert main(["eval", str(seg), "--human", str(human), "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    # MAP 1.0, 2.083, 5.0 s vs human 1.1, 2.0, 7.5: two hits, one FP, one miss, over 10 s
    p = rep["point"]
    assert (p["hit_rate"], p["fp_per_s"], p["n_samples"]) == (pytest.approx(2 / 3), pytest.approx(0.1), 1)
    lam, chance = poisson_at_fp(0.1, np.array([1.1, 2.0, 7.5]), 1200, 1 / 120)
    assert p["poisson_same_fp"]["hit_rate"] == pytest.approx(chance)
    assert p["above_chance"] == pytest.approx(2 / 3 - chance)
    # three samples: the MAP (2 hits, 1 FP); 1.0 & 5.0 s (1 hit, 1 FP); frame 0 dropped, 1.083 & 7.5 s (2 hits)
    d = rep["density"]
    assert d["n_samples"] == 3 and not d["converged"]
    assert d["hit_rate"] == pytest.approx((2 / 3 + 1 / 3 + 2 / 3) / 3)
    assert d["fp_per_s"] == pytest.approx((1 + 1 + 0) / 3 / 10)
    assert len(rep["poisson_line"]["rates"]) == 41
    text = capsys.readouterr().out
    assert "hit rate" in text and "0.667" in text


def test_eval_online_jsonl_and_label_file(tmp_path):
    lines = [{"type": "stream_open", "dt": 1 / 120},
             {"type": "boundary", "id": "s:468", "frame": 468, "time": 3.9, "p": 0.4, "revision": 0},
             {"type": "boundary", "id": "s:468", "frame": 468, "time": 3.9, "p": 0.8, "revision": 1},
             {"type": "boundary", "id": "s:1212", "frame": 1212, "time": 10.1, "p": 0.3},
             {"type": "boundary", "id": "s:3000", "frame": 3000, "time": 25.0, "p": 0.9},
             {"type": "stream_closed", "frames": 4592}]
    path = tmp_path / "online.jsonl"
    path.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    m = load_machine(path, min_p=0.5)
    assert m.boundary_times.tolist() == pytest.approx([3.9, 25.0]) and m.T == 4592
    out = tmp_path / "ev.json"
    labels = "tests/data/labels/13_29.txt"   # boundaries 3.9, 10.1, 16.0, 22.5, 31.7 s
    assert main(["eval", str(path), "--human", labels, "--min-p", "0.5", "--json", str(out), "--quiet"]) == 0
    p = json.loads(out.read_text())["point"]
    assert p["hit_rate"] == pytest.approx(1 / 5) and p["fp_per_s"] == pytest.approx(1 / (4592 / 120))


def test_eval_csv_machine_against_keypresses(tmp_path):
    rng = np.random.default_rng(0)
    truth = np.arange(1.0, 9.0, 1.0)
    kp = simulate_keypresses(truth, 15, 10.0, rng, delay=0.2, jitter=0.05)
    human = tmp_path / "kp.json"
    human.write_text(json.dumps({"presses": [t.tolist() for t in kp.trials], "duration": 10.0}))
    machine = tmp_path / "m.csv"
    machine.write_text("\n".join(f"{t + 0.1:.3f}" for t in truth) + "\n")
    out = tmp_path / "ev.json"
    assert main(["eval", str(machine), "--human", str(human), "--fps", "30", "--json", str(out), "--quiet"]) == 0
    rep = json.loads(out.read_text())
    assert rep["human"]["kind"] == "keypress density" and rep["dt"] == pytest.approx(1 / 30)
    p = rep["point"]
    assert p["converged"] and p["hit_rate_se"] <= 1e-3
    assert p["hit_rate"] > 0.9 and p["fp_per_s"] < 0.1
    assert p["above_chance"] > 0.5


def test_eval_errors(tmp_path, capsys):
    machine = tmp_path / "m.csv"
    machine.write_text("1.0\n")
    human = tmp_path / "h.csv"
    human.write_text("1.0\n")
    assert main(["eval", str(machine), "--human", str(human)]) == 1
    assert "--duration" in capsys.readouterr().err
    assert main(["eval", str(tmp_path / "missing.json"), "--human", str(human)]) == 1


def test_online_jsonl_with_several_streams(tmp_path):
    rows = [{"type": "update", "stream": "a", "frame": 599, "lag": 30, "p": 0.1},
            {"type": "boundary", "stream": "a", "frame": 120, "time": 1.0, "p": 0.9, "id": "a:120"},
            {"type": "boundary", "stream": "b", "frame": 240, "time": 2.0, "p": 0.9, "id": "b:240"}]
    path = tmp_path / "two.jsonl"
    path.write_text("\n".join(json.dumps(r) for r in rows))
    with pytest.raises(ValueError, match="--stream"):
        load_machine(path)
    m = load_machine(path, stream="b")
    assert m.boundary_times.tolist() == [2.0] and m.T is None and m.dt == pytest.approx(1 / 120)
    a = load_machine(path, stream="a")
    assert a.boundary_times.tolist() == [1.0] and a.T == 600 and a.duration == pytest.approx(5.0)
