"""Issue 18 item 6: the advertised workflow `calibrate` -> `segment --profile` -> `plot segmentation` draws (and
the same for `segment --auto` and the default calibrated `segment`), on the CMU 86_01 excerpt (120 Hz): the
segmentation is at the 30 Hz analysis rate (block means of 4 frames) and the figure puts it on the input's
time base."""
from __future__ import annotations

import json
from pathlib import Path

import matplotlib
import numpy as np
import pytest

from actseg.client.cli.main import main
from tests.helpers import REPO

matplotlib.use("Agg", force=True)

EXCERPT = str(REPO / "tests" / "data" / "cmu" / "86_01_excerpt.amc")
FAST = ["--orders", "1", "--refine-evals", "0"]          # one order, the coarse grid: seconds, not minutes


def _is_png(path: Path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


@pytest.fixture(scope="module")
def profile_segmentation(tmp_path_factory):
    d = tmp_path_factory.mktemp("workflow")
    assert main(["calibrate", EXCERPT, "--channels", "arms", "--out", str(d / "arms.toml"), "--quiet", *FAST]) == 0
    assert main(["segment", EXCERPT, "--channels", "arms", "--profile", str(d / "arms.toml"),
                 "--json", str(d / "seg.json"), "--quiet"]) == 0
    return d, json.loads((d / "seg.json").read_text())


def test_calibrate_segment_profile_plot_draws(profile_segmentation, capsys):
    d, seg = profile_segmentation
    assert (seg["T"], seg["decimation"]) == (90, 4) and seg["dt"] == pytest.approx(4 / 120)
    out = d / "fig.png"
    assert main(["plot", "segmentation", EXCERPT, "--json", str(d / "seg.json"), "--out", str(out)]) == 0
    assert _is_png(out)
    assert f"wrote {out}" in capsys.readouterr().out


@pytest.mark.parametrize("how", [["--auto"], []], ids=["auto", "default-calibrated"])
def test_segment_auto_output_draws(tmp_path, how):
    seg_path = tmp_path / "seg.json"
    assert main(["segment", EXCERPT, "--channels", "arms", *how, *FAST, "--json", str(seg_path), "--quiet"]) == 0
    seg = json.loads(seg_path.read_text())
    assert seg["decimation"] == 4 and seg["T"] == 90
    out = tmp_path / "fig.png"
    assert main(["plot", "segmentation", EXCERPT, "--json", str(seg_path), "--out", str(out),
                 "--start", "0.5", "--end", "2.5"]) == 0
    assert _is_png(out)


def test_the_figure_is_on_the_inputs_time_base(profile_segmentation):
    from actseg.client.cli.commands.plot import _map_fit, analysis_decimation
    from actseg.client.plotting import plot_segmentation
    from actseg.client.readers import load_recording
    from actseg.service.online.decimation import block_means

    _d, seg = profile_segmentation
    rec = load_recording(EXCERPT, channels=seg["channels"])
    assert rec.X.shape == (360, 8)
    k = analysis_decimation(seg, 360, rec.dt, "in", "seg")
    assert k == 4
    traj = _map_fit(seg, block_means(rec.X, k))
    assert traj.shape == (90, 8)
    fig = plot_segmentation(rec.X, rec.dt, rec.channels, seg["boundary_prob"], map_boundaries=seg["map_boundaries"],
                            trajectory=traj, decimation=k)
    top, _second, density = fig.axes[:3]
    # the traces at the input's 360 frames over 0 .. 359/120 s
    trace = top.lines[0]
    assert len(trace.get_xdata()) == 360 and trace.get_xdata()[-1] == pytest.approx(359 / 120)
    # the fit at the 90 block centres (frames 1.5, 5.5, ... of the input)
    fit = top.lines[1]
    assert len(fit.get_xdata()) == 90 and fit.get_xdata()[0] == pytest.approx(1.5 / 120)
    # MAP boundaries where segment says they are (the starts of their blocks)
    vlines = sorted({float(line.get_xdata()[0]) for line in top.lines if len(line.get_xdata()) == 2
                     and line.get_xdata()[0] == line.get_xdata()[1]})
    expected = [t for b, t in zip(seg["map_boundaries"], seg["map_boundary_times"]) if b > 0]
    assert len(expected) >= 2
    assert vlines == pytest.approx(expected)
    # the density in boundaries per second of the analysis frame (dt * 4)
    dens = density.lines[0].get_ydata()
    assert len(dens) == 90 and float(np.max(dens)) == pytest.approx(max(seg["boundary_prob"]) * 30.0)
    import matplotlib.pyplot as plt
    plt.close(fig)


def test_a_segmentation_of_another_rate_is_still_refused(profile_segmentation, tmp_path, capsys):
    d, _seg = profile_segmentation
    assert main(["plot", "segmentation", EXCERPT, "--json", str(d / "seg.json"), "--out", str(tmp_path / "x.png"),
                 "--fps", "60"]) == 1
    err = capsys.readouterr().err
    assert "has 360 frames at dt=0.0166667 s, decimated by 4 to 90 frames at dt=0.0666667 s," in err
    assert "T=90 at dt=0.0333333 s (decimation 4)" in err
