"""`actseg plot` and the plotting package: PNGs are written, matplotlib stays optional."""
import json
import sys

import numpy as np
import pytest

from actseg.client.cli.main import main

pytest.importorskip("matplotlib")


def _recording_and_segmentation(tmp_path):
    """6 s of two piecewise-linear channels at 30 Hz (breaks at 2 s and 4 s), segmented by `actseg segment`."""
    rng = np.random.default_rng(0)
    dt, T = 1 / 30, 180
    t = np.arange(T) * dt
    X = np.stack([np.where(t < 2, 0.3 * t, 0.6 - 0.5 * (t - 2)), np.where(t < 4, 0.2, -0.3 + 0.1 * t)], axis=1)
    X = X + rng.normal(0, 0.01, X.shape)
    np.savez(tmp_path / "rec.npz", X=X, dt=dt)
    assert main(["segment", str(tmp_path / "rec.npz"), "--order", "1", "--noise-sd", "0.01", "--max-boundaries",
                 "10", "--max-segment-s", "6", "--json", str(tmp_path / "seg.json"), "--quiet"]) == 0
    return json.loads((tmp_path / "seg.json").read_text())


def _is_png(path):
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


def test_plot_segmentation_with_labels_and_keypresses(tmp_path):
    seg = _recording_and_segmentation(tmp_path)
    assert seg["map_boundaries"] == pytest.approx([60, 120], abs=2)
    (tmp_path / "h.csv").write_text("2.0\n4.1\n")
    out = tmp_path / "fig.png"
    assert main(["plot", "segmentation", str(tmp_path / "rec.npz"), "--json", str(tmp_path / "seg.json"),
                 "--human", str(tmp_path / "h.csv"), "--out", str(out)]) == 0
    assert _is_png(out)
    kp = {"presses": [[2.2, 4.3], [2.25, 4.2], [2.3], [4.35]], "duration": 6.0}
    (tmp_path / "kp.json").write_text(json.dumps(kp))
    out2 = tmp_path / "fig2.png"
    assert main(["plot", "segmentation", str(tmp_path / "rec.npz"), "--json", str(tmp_path / "seg.json"),
                 "--human", str(tmp_path / "kp.json"), "--out", str(out2), "--start", "1", "--end", "5"]) == 0
    assert _is_png(out2)


def test_map_fit_follows_the_segments(tmp_path):
    from actseg.client.cli.commands.plot import _map_fit

    seg = _recording_and_segmentation(tmp_path)
    X = np.load(tmp_path / "rec.npz")["X"]
    fit = _map_fit(seg, X)
    assert fit.shape == X.shape
    assert np.sqrt(np.mean((fit - X) ** 2)) < 0.02          # piecewise linear data, order-1 fit


def test_plot_hit_fp_from_eval_reports(tmp_path):
    _recording_and_segmentation(tmp_path)
    (tmp_path / "h.csv").write_text("2.0\n4.1\n")
    rep = tmp_path / "ev.json"
    assert main(["eval", str(tmp_path / "seg.json"), "--human", str(tmp_path / "h.csv"), "--json", str(rep),
                 "--quiet"]) == 0
    out = tmp_path / "roc.png"
    assert main(["plot", "roc", str(rep), str(rep), "--labels", "a", "b", "--out", str(out)]) == 0
    assert _is_png(out)
    assert main(["plot", "hit-fp", str(rep), "--labels", "a", "b", "--out", str(out)]) == 1


def test_missing_matplotlib_is_a_clear_error(tmp_path, monkeypatch, capsys):
    from actseg.client import plotting

    _recording_and_segmentation(tmp_path)
    monkeypatch.setitem(sys.modules, "matplotlib", None)     # import matplotlib now raises ImportError
    with pytest.raises(plotting.PlottingUnavailable, match=r"actseg\[plot\]"):
        plotting.pyplot()
    assert main(["plot", "segmentation", str(tmp_path / "rec.npz"), "--json", str(tmp_path / "seg.json"),
                 "--out", str(tmp_path / "x.png")]) == 3
    assert "pip install" in capsys.readouterr().err
