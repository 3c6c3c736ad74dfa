"""`actseg segment` defaults (issue 15, part 3): no options = the calibrated movement level; no band creates a
boundary (chosen from the prior, grown while the fit reaches it, reported when it still does); time scales
follow the recording's rate, and a recording at dt = 1 is analysed in frames."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from actseg.client.cli.main import main
from actseg.service import GaussWishartPoly
from actseg.service.calibration import calibrate
from actseg.service.calibration.search import calibrate_movements
from actseg.service.offline import BayesianBinning, RenewalSmoother
from actseg.service.offline.band import at_cap, expected_at_cap, prior_band
from tests.helpers import DATA

EXCERPT = DATA / "evaluation" / "14_14_arms_30hz.npz"      # 10 s of CMU 14_14 arm angles at 30 Hz
AMC_86 = DATA / "cmu" / "86_01_excerpt.amc"                   # 3 s of CMU 86_01 at 120 Hz
FPS = 30.0


def _segment(tmp_path, *argv, name="out.json"):
    out = tmp_path / name
    assert main(["segment", *map(str, argv), "--json", str(out), "--quiet"]) == 0
    return json.loads(out.read_text())


@pytest.fixture(scope="module")
def long_segment(tmp_path_factory):
    """20 s at 30 Hz, 3 channels: a 3-s cubic, a clean 12-s linear drift (frames 90..449), a 5-s cubic."""
    rng = np.random.default_rng(3)
    T, L = 600, 3
    X = np.empty((T, L))
    for a, b, order in [(0, 90, 3), (90, 450, 1), (450, 600, 3)]:
        t = np.arange(b - a)[:, None] / FPS
        c = rng.normal(0, 1, (order + 1, L)) * (0.6 if order == 3 else 0.05)
        X[a:b] = sum(c[k] * t ** k for k in range(order + 1))
    X += rng.normal(0, 0.01, X.shape)
    path = tmp_path_factory.mktemp("long") / "long.npz"
    np.savez(path, X=X, dt=1 / FPS, channels=np.array(["p.tx", "p.ty", "p.tz"]))     # lengths: not unwrapped
    return path, X


def test_no_options_is_the_calibrated_movement_level(tmp_path):
    d = _segment(tmp_path, EXCERPT)
    assert d["priors"]["source"] == "calibrated" and d["method"] == "renewal"
    assert d["profile"]["granularity"] == "movements" and d["calibration"]["orders"] == [0, 1, 2, 3, 4]
    assert d["model"]["order"] == 4 and d["hazard"] == pytest.approx(1 / 30) and d["decimation"] == 1
    # the band: (1 + 299/30) (29/30)^L <= 1e-3 first at L = 275 of the 300 frames, and nothing reaches it
    assert d["band"] == {"chosen_by": "prior tail", "rule_frames": 275, "limit_frames": 300, "start_frames": 275,
                         "frames": 275, "s": pytest.approx(275 / 30)}
    assert d["cap_reached"] is None and d["calibration"]["band"]["reached"] is False
    # exactly the API's calibration (type-II ML, movement level) followed by the renewal smoother
    with np.load(EXCERPT) as z:
        X, dt = z["X"].astype(float), float(z["dt"])
    res = calibrate(X, dt, granularity="movements")
    prof = res.profile
    assert prof.order == 4 and d["calibration"]["log_evidence"] == pytest.approx(res.best.log_evidence, rel=1e-12)
    ref = RenewalSmoother(prof.model(8, dt), hazard=prof.hazard(dt), max_segment_len=275).fit(X)
    np.testing.assert_allclose(d["boundary_prob"], ref.boundary_prob, atol=1e-12)
    assert d["map_boundaries"] == ref.map_boundaries and 15 <= len(d["map_boundaries"]) <= 30


def test_paper_priors_are_explicit_and_the_band_invents_nothing(tmp_path):
    """The old default on 3 s of 86_01 (all 62 channels): a 2-s cap forced a boundary at 2.00 s (P = 1)."""
    capped = _segment(tmp_path, AMC_86, "--priors", "paper", "--max-segment-s", 2, name="capped.json")
    assert capped["map_boundary_times"] == [2.0] and capped["posterior_M"][1] == pytest.approx(1.0)
    assert capped["cap_reached"]["map_segments"] == [[0, 240]]
    d = _segment(tmp_path, AMC_86, "--priors", "paper")
    assert d["priors"]["source"] == "paper" and d["method"] == "binning" and d["model"]["order"] == 3
    assert d["model"]["noise_sd"] == pytest.approx(0.05) and d["model"]["coef_var"] == pytest.approx(160.0)
    # binning's band is the whole recording (no cap): one segment, and the evidence the cap cost
    assert d["band"]["chosen_by"] == "recording" and d["max_segment_len"] == 360 and d["cap_reached"] is None
    assert d["map_boundaries"] == [] and d["posterior_M"][0] == pytest.approx(1.0)
    assert d["log_evidence"] - capped["log_evidence"] == pytest.approx(1707.75, abs=0.01)


def test_a_long_clean_segment_is_not_cut_the_band_grows(tmp_path, long_segment):
    path, X = long_segment
    d = _segment(tmp_path, path, "--order", 3, "--noise-sd", 0.01, "--method", "renewal")
    # the prior band (1 + 599/30) (29/30)^L <= 1e-3 is 294 frames (9.8 s): the 12-s segment reaches it, so the
    # band doubles to 588 frames and the segment stands whole
    assert d["band"]["start_frames"] == 294 and d["band"]["frames"] == 588 and d["cap_reached"] is None
    assert d["hazard"] == pytest.approx(1 / 30)
    assert len(d["map_boundaries"]) == 2 and np.allclose(d["map_boundaries"], [90, 450], atol=2)
    ref = RenewalSmoother(GaussWishartPoly(dims=3, order=3, dt=1 / FPS, noise_sd=0.01), hazard=1 / 30,
                          max_segment_len=588).fit(X)
    np.testing.assert_allclose(d["boundary_prob"], ref.boundary_prob, atol=1e-12)


def test_a_segment_at_the_cap_is_warned_about_and_written(tmp_path, long_segment, capsys):
    path, _ = long_segment
    out = tmp_path / "cap.json"
    assert main(["segment", str(path), "--order", "3", "--noise-sd", "0.01", "--method", "renewal",
                 "--max-segment-s", "6", "--samples", "20", "--json", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "warning: segments reach the cap of 180 frames (6 s; set by --max-segment-s)" in err
    assert "raise --max-segment-s" in err
    d = json.loads(out.read_text())
    cap = d["cap_reached"]
    assert cap["max_segment_len"] == 180 and cap["max_segment_s"] == pytest.approx(6.0)
    assert len(cap["map_segments"]) >= 1 and all(b - a == 180 for a, b in cap["map_segments"])
    assert all(90 - 2 <= a and b <= 450 + 2 for a, b in cap["map_segments"])     # inside the long segment
    assert cap["samples"] == 20 and cap["samples_at_cap"] >= 1 and cap["expected_segments_at_cap"] > 1e-3
    assert len(d["map_boundaries"]) >= 3                                           # the cap cut it


def test_dt_1_is_analysed_in_frames(tmp_path, capsys):
    with np.load(EXCERPT) as z:
        X, dt, channels = z["X"].astype(float), float(z["dt"]), z["channels"]
    frames = tmp_path / "frames.npz"
    np.savez(frames, X=X, dt=1.0, channels=channels)
    out = tmp_path / "f.json"
    assert main(["segment", str(frames), "--priors", "paper", "--method", "renewal", "--json", str(out)]) == 0
    captured = capsys.readouterr()
    assert "dt = 1: no physical rate" in captured.err and "times in frames" in captured.out
    d = json.loads(out.read_text())
    # a 30-frame mean segment (not a hazard of 0.5) and a 275-frame band (not 2 frames), in frames
    assert d["dt"] == 1.0 and d["time_unit"] == "frames" and d["hazard"] == pytest.approx(1 / 30)
    assert d["max_segment_len"] == 275 and d["max_segment_s"] == 275.0
    assert d["map_boundary_times"] == [float(b) for b in d["map_boundaries"]]
    # the same numbers as the recording at 30 Hz: frames are analysed at 30 per time unit
    real = _segment(tmp_path, EXCERPT, "--priors", "paper", "--method", "renewal", name="r.json")
    np.testing.assert_allclose(d["boundary_prob"], real["boundary_prob"], atol=1e-12)
    assert d["map_boundaries"] == real["map_boundaries"] and len(d["map_boundaries"]) > 3
    # calibrating works in frames too: no decimation, the same profile as at 30 Hz
    cal = _segment(tmp_path, frames, "--orders", 3, "--refine-evals", 30, name="c.json")
    cal30 = _segment(tmp_path, EXCERPT, "--orders", 3, "--refine-evals", 30, name="c30.json")
    assert cal["decimation"] == 1 and cal["hazard"] == pytest.approx(1 / 30)
    np.testing.assert_allclose(cal["boundary_prob"], cal30["boundary_prob"], atol=1e-12)


def test_calibration_band_grows_when_the_data_reach_it(long_segment):
    _, X = long_segment
    res = calibrate_movements(X, 1 / FPS, orders=(1,), refine_orders=0, noise_grid=(0.003, 0.01, 0.03),
                              coef_var_grid=(1e2, 1e3, 1e4))
    band = res.extra["band"]
    assert band["start_frames"] == 294 and band["frames"] == 588 and band["reached"] is False
    assert res.profile.max_segment_s == pytest.approx(588 / FPS)
    # a fixed band that the 12-s segment exceeds is reported, not hidden
    fixed = calibrate_movements(X, 1 / FPS, orders=(1,), refine_orders=0, noise_grid=(0.003, 0.01, 0.03),
                                coef_var_grid=(1e2, 1e3, 1e4), max_segment_s=6.0)
    assert fixed.extra["band"]["frames"] == 180 and fixed.extra["band"]["reached"] is True
    assert fixed.extra["band"]["orders_at_cap"] == [1]


def test_prior_band_and_the_cap_mass():
    # constant hazard: the smallest L with (1 + (T-1) h) (1-h)^L <= 1e-3
    for h, T in [(1 / 30, 300), (1 / 30, 600), (1 / 120, 4800), (0.2, 50)]:
        L = prior_band(h, T)
        tail = lambda n: (1 + (T - 1) * h) * (1 - h) ** n
        assert L == T or (tail(L) <= 1e-3 < tail(L - 1))
    assert prior_band(1 / 30, 300) == 275 and prior_band(1 / 120, 4800) == 1270 and prior_band(1 / 30, 100) == 100
    # the posterior mass at the cap: one column of the full segment posterior, both methods
    rng = np.random.default_rng(0)
    X = np.cumsum(rng.normal(0, 0.05, (120, 2)), axis=0)
    model = GaussWishartPoly(dims=2, order=1, dt=1 / FPS, noise_sd=0.05)
    for res in (RenewalSmoother(model, hazard=0.05, max_segment_len=25).fit(X),
                BayesianBinning(model, max_boundaries=30, max_segment_len=25).fit(X)):
        full = res.segment_logpost()[:, 24]
        assert expected_at_cap(res) == pytest.approx(float(np.exp(full[np.isfinite(full)]).sum()), rel=1e-9)
    assert at_cap([10, 35], 60, 25) == [(10, 35), (35, 60)] and at_cap([10], 60, 60) == []
    assert math.isfinite(expected_at_cap(res))


def test_an_outside_bvh_file_gets_no_invented_boundaries(tmp_path, capsys):
    """5 s of the bvh-python project's MocapBank file (60 channels, 30 Hz; nobody here recorded it): the old 2-s
    cap put MAP boundaries at exactly 2.00 and 4.00 s; the band of the whole recording leaves the one at 3.87 s."""
    path = DATA / "bvh" / "mocapbank_excerpt.bvh"
    capped = _segment(tmp_path, path, "--priors", "paper", "--max-segment-s", 2, name="capped.json")
    assert capped["map_boundaries"] == [60, 120] and capped["cap_reached"]["map_segments"] == [[0, 60], [60, 120]]
    assert "segments reach the cap of 60 frames" in capsys.readouterr().err
    d = _segment(tmp_path, path, "--priors", "paper")
    assert d["T"] == 150 and d["max_segment_len"] == 150 and d["cap_reached"] is None
    assert d["map_boundaries"] == [116] and d["map_boundary_times"] == pytest.approx([3.87], abs=0.005)
    assert d["log_evidence"] - capped["log_evidence"] == pytest.approx(1266.87, abs=0.01)
