"""Issue 18 item 4: no data must not give a confident answer. Too little observed data is an error naming the file
and the fraction observed; partially missing frames are reported; data far from the noise scale get a hint."""
from __future__ import annotations

import json

import numpy as np
import pytest

from actseg.client.cli.main import main
from actseg.client.readers import load_recording
from tests.helpers import REPO

EXCERPT = "tests/data/cmu/86_01_excerpt.amc"


@pytest.fixture(scope="module")
def arms(tmp_path_factory):
    """The 86_01 excerpt's arm channels (360 frames at 120 Hz, radians) as an .npz to damage."""
    rec = load_recording(REPO / EXCERPT, channels="arms")
    assert rec.X.shape == (360, 8) and np.isfinite(rec.X).all()
    return rec


def _save(path, X, rec, dt=None):
    np.savez(path, X=X, dt=rec.dt if dt is None else dt, channels=np.array(rec.channels))
    return path


def test_all_nan_file_is_an_error_naming_the_file_and_the_fraction(tmp_path, capsys, arms):
    path = _save(tmp_path / "all_nan.npz", np.full_like(arms.X, np.nan), arms)
    for priors in (["--priors", "paper"], []):           # the paper's priors and the default calibration
        assert main(["segment", str(path), "--quiet", "--json", str(tmp_path / "o.json"), *priors]) == 1
        err = capsys.readouterr().err
        assert str(path) in err and "too little observed data" in err
        assert "0% of the frames have every channel observed (0 of 360" in err
        assert "no channel has any value" in err
        assert not (tmp_path / "o.json").exists()
    assert main(["calibrate", str(path), "--out", str(tmp_path / "p.toml"), "--quiet"]) == 1
    assert "0 of 360" in capsys.readouterr().err


def test_a_nan_in_every_frame_is_an_error_at_the_input_rate(tmp_path, capsys, arms):
    X = arms.X.copy()
    X[np.arange(360), np.arange(360) % 8] = np.nan      # one channel missing in every frame, a different one each
    path = _save(tmp_path / "nan_every_frame.npz", X, arms)
    assert main(["segment", str(path), "--priors", "paper", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert f"{path}: too little observed data: 0% of the frames" in err and "nothing to segment" in err
    # the analysis rate's block means (4 frames at 120 -> 30 Hz) fill each channel in: 90 of 90 analysis frames
    out = tmp_path / "seg.json"
    assert main(["segment", str(path), "--json", str(out), "--refine-evals", "0", "--orders", "1"]) == 0
    text = capsys.readouterr().out
    assert "360 of 360 frames partially missing" in text
    seg = json.loads(out.read_text())
    assert seg["observed"]["input"] == {"frames": 360, "complete": 0, "partially_missing": 360,
                                        "all_missing": 0, "fraction": 0.0}
    assert seg["observed"]["analysis"]["complete"] == 90 and seg["observed"]["decimation"] == 4


def test_too_few_observed_frames_threshold_and_override(tmp_path, capsys, arms):
    X = arms.X.copy()
    X[:216, 3] = np.nan                                   # rradius.rx missing in 60% of the frames
    path = _save(tmp_path / "occluded.npz", X, arms)
    assert main(["segment", str(path), "--priors", "paper", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "40% of the frames have every channel observed (144 of 360" in err
    assert "at least 50% needed (--min-observed F accepts less)" in err
    assert "most often missing: rradius.rx 60%" in err
    out = tmp_path / "seg.json"
    assert main(["segment", str(path), "--priors", "paper", "--min-observed", "0.3", "--json", str(out)]) == 0
    assert "216 of 360 frames partially missing" in capsys.readouterr().out


def test_partially_missing_frames_are_reported(tmp_path, capsys, arms):
    X = arms.X.copy()
    X[100:190, 0] = np.nan                                # 90 frames lack one channel
    X[300:310] = np.nan                                   # 10 frames lack every channel
    path = _save(tmp_path / "gaps.npz", X, arms)
    out = tmp_path / "seg.json"
    assert main(["segment", str(path), "--priors", "paper", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert ("missing: 90 of 360 frames partially missing (some channels NaN), 10 of 360 frames with no channel "
            "observed; skipped by the model") in text
    seg = json.loads(out.read_text())
    assert seg["observed"]["input"]["complete"] == 260
    assert seg["observed"]["input"]["fraction"] == pytest.approx(260 / 360)
    assert "hints" not in seg                            # radians under a radian prior: no scale hint


def test_millimetres_under_the_papers_radian_prior_get_a_hint(tmp_path, capsys, arms):
    mm = 1000.0 * np.sin(arms.X)                         # a 1 m lever at each joint: positions in mm
    path = tmp_path / "positions_mm.npz"
    np.savez(path, X=mm, dt=arms.dt, channels=np.array([f"marker{j}.x" for j in range(8)]))
    out = tmp_path / "seg.json"
    assert main(["segment", str(path), "--priors", "paper", "--quiet", "--json", str(out)]) == 0
    err = capsys.readouterr().err
    ratio = float(np.median(np.nanstd(mm, axis=0)) / 0.05)
    assert ratio > 1000
    assert f"times the noise scale noise_sd 0.05 (the paper's priors, radians)" in err
    assert "Positions in mm" in err
    assert json.loads(out.read_text())["hints"][0].startswith("the data's spread (median channel s.d.")


def test_calibration_at_the_searchs_edge_gets_a_hint(tmp_path, capsys, arms):
    um = 1e6 * np.sin(arms.X)                            # micrometres: the evidence wants noise_sd >> 10
    path = tmp_path / "positions_um.npz"
    np.savez(path, X=um, dt=arms.dt, channels=np.array([f"marker{j}.x" for j in range(8)]))
    out = tmp_path / "seg.json"
    assert main(["segment", str(path), "--quiet", "--orders", "1", "--refine-evals", "0",
                 "--json", str(out)]) == 0
    err = capsys.readouterr().err
    assert "the calibrated noise scale is at the largest noise scale the calibration searches (10) for 8 of 8" in err
    assert "hints" in json.loads(out.read_text())
    assert main(["calibrate", str(path), "--out", str(tmp_path / "um.toml"), "--quiet", "--orders", "1",
                 "--refine-evals", "0"]) == 0
    assert "actseg calibrate: warning: the calibrated noise scale is at the largest noise scale the calibration " \
           "searches (10) for 8 of 8" in capsys.readouterr().err
