"""Calibration on synthetic piecewise polynomials: the evidence recovers the noise scale of every channel and
the true polynomial order; the rescaling identity behind the fast evidence is exact."""
import math

import numpy as np
import pytest

from actseg.service.calibration import RenewalEvidence, calibrate, calibrate_movements, make_model
from actseg.service.calibration.search import decimate
from actseg.service.offline import fit_renewal_table
from actseg.service.offline.table import build_table

DT = 1 / 30
TRUE_SD = np.array([0.01, 0.03, 0.02])
SMALL_NOISE_GRID = (0.003, 0.01, 0.03, 0.1)
SMALL_CV_GRID = (1e2, 1e3, 1e4)


def piecewise_polynomial(order: int, sd: np.ndarray, T: int = 600, seed: int = 0):
    """Segments of 20..49 frames (0.7-1.6 s), each a random polynomial of exactly `order`, plus white noise."""
    rng = np.random.default_rng(seed)
    L = sd.size
    X = np.zeros((T, L))
    t = 0
    while t < T:
        n = int(rng.integers(20, 50))
        tt = np.arange(n) * DT
        a = rng.normal(0, 1, (L, order + 1)) * 3.0 * 2.0 ** -np.arange(order + 1)
        a[:, 0] = rng.normal(0, 0.5, L)
        X[t:t + n] = (a @ tt[None, :] ** np.arange(order + 1)[:, None]).T[:T - t]
        t += n
    return X + rng.normal(0, 1, (T, L)) * sd


def test_rescaled_evidence_equals_the_model_evidence_with_missing_frames():
    X = piecewise_polynomial(2, TRUE_SD, T=200, seed=5)
    X[17:20] = np.nan
    sd = np.array([0.02, 0.05, 0.011])
    for velocity_prec in (1.0, 30.0):
        ev = RenewalEvidence(X, DT, max_segment_len=60, velocity_prec=velocity_prec)
        direct = fit_renewal_table(build_table(make_model(3, DT, 2, sd, 500.0, None, velocity_prec), X, 60),
                                   0.05).log_evidence
        assert ev(2, sd, 500.0, 0.05) == pytest.approx(direct, abs=1e-8 * abs(direct))
    assert ev.evaluations == 1
    ev(2, sd, 500.0, 0.05)                      # cached
    assert ev.evaluations == 1


@pytest.mark.parametrize("true_order", [1, 3])
def test_calibration_recovers_noise_scale_and_order(true_order):
    X = piecewise_polynomial(true_order, TRUE_SD, seed=true_order)
    res = calibrate_movements(X, DT, orders=(0, 1, 2, 3, 4), refine_orders=2, max_refine_evals=60,
                              max_segment_s=2.5, noise_grid=SMALL_NOISE_GRID, coef_var_grid=SMALL_CV_GRID)
    assert res.profile.order == true_order
    # Within 15% on every channel (measured: 2-9% off, the Wishart prior's and the segmentation's share).
    np.testing.assert_allclose(res.profile.noise_sd, TRUE_SD, rtol=0.15)
    best = res.best
    assert best.refined and best.log_evidence >= best.grid_log_evidence
    # the surface is the coarse grid, orders x noise x coef_var, extended past any edge holding a maximum
    grid = np.asarray(res.surface["log_evidence"])
    n_sd, n_cv = len(res.surface["noise_grid"]), len(res.surface["coef_var_grid"])
    assert grid.shape == (5, n_sd, n_cv) and n_sd >= 4 and n_cv >= 3
    for a in range(5):
        i, j = np.unravel_index(np.argmax(grid[a]), grid[a].shape)
        assert 0 < i < n_sd - 1 and 0 < j < n_cv - 1
    assert res.evaluations <= grid.size + 2 * (60 + 5)


def test_calibrate_decimates_and_records_provenance():
    X = piecewise_polynomial(1, TRUE_SD, T=600, seed=11)
    X120 = np.repeat(X, 4, axis=0)                          # "120 Hz": every 4th frame is the 30 Hz series
    res = calibrate(X120, DT / 4, orders=(1,), refine_orders=0, analysis_fps=30.0, source="synthetic")
    assert res.decimation == 4 and res.dt == pytest.approx(DT)
    prov = res.profile.provenance
    assert prov["decimation"] == 4 and prov["analysis_fps"] == pytest.approx(30.0) and prov["input"] == "synthetic"
    assert res.profile.fps == pytest.approx(30.0)
    assert prov["log_evidence"] == pytest.approx(res.best.log_evidence)
    Xd, dtd, k = decimate(X120, DT / 4, None)
    assert k == 1 and Xd is X120


def test_activity_recipe_scales_with_the_data():
    X = piecewise_polynomial(0, TRUE_SD, T=300, seed=2)
    res = calibrate(X, DT, granularity="activities", analysis_fps=None)
    p = res.profile
    assert p.granularity == "activities" and p.order == 0
    np.testing.assert_allclose(p.noise_sd, np.nanstd(X, axis=0), rtol=1e-12)
    assert p.hazard(DT) == pytest.approx(DT / 5.0)
    # the informational surface: evidence keeps rising towards small factors (why it is a recipe, not a fit)
    ev = res.surface["log_evidence"]
    assert all(math.isfinite(v) for v in ev) and ev[0] > ev[-1]


def test_bad_input():
    with pytest.raises(ValueError):
        calibrate(np.zeros((1, 3)), DT)
    with pytest.raises(ValueError):
        calibrate(np.zeros((10, 3)), DT, granularity="gestures")


def test_zero_velocity_prior_moves_boundaries_to_still_moments():
    """A sinusoid (0.7 Hz, 10 s): cubic segments without the prior start where the speed is highest; with the
    velocity coefficient's precision x100 they start at the turning points (measured ratios 1.39 and 0.14)."""
    from actseg.service.offline import RenewalSmoother

    t = np.arange(300) * DT
    X = np.sin(2 * np.pi * 0.7 * t + 0.3)[:, None] + np.random.default_rng(0).normal(0, 0.01, (300, 1))
    speed = np.abs(np.cos(2 * np.pi * 0.7 * t + 0.3))
    ratio = {}
    for f in (1.0, 100.0):
        res = RenewalSmoother(make_model(1, DT, 3, 0.01, 1e4, None, f), hazard=DT, max_segment_len=120).fit(X)
        p = res.boundary_prob
        ratio[f] = float(p @ speed / p.sum() / speed.mean())
        assert 12 < p.sum() < 16                                     # ~2 segments per 1.43 s cycle either way
    assert ratio[1.0] > 1.3 and ratio[100.0] < 0.2


def test_fit_hazard_finds_the_segment_rate():
    """Segments of 20..49 frames (mean 34.5 frames = 1.15 s): the evidence-fitted mean duration is close."""
    X = piecewise_polynomial(1, TRUE_SD, seed=4)
    res = calibrate_movements(X, DT, orders=(1,), fit_hazard=True, mean_segment_s=0.3, max_refine_evals=60,
                              max_segment_s=2.5, noise_grid=SMALL_NOISE_GRID, coef_var_grid=SMALL_CV_GRID)
    assert 0.8 < res.profile.mean_segment_s < 1.6
    assert res.profile.hazard(DT) == pytest.approx(res.best.hazard)
