"""`actseg segment` on a small .npz: the JSON contract, agreement with the API, the human summary, errors."""
from __future__ import annotations

import json

import numpy as np
import pytest

from actseg.client.cli.main import main
from actseg.service import BernoulliBeta, GaussWishartPoly
from actseg.service.offline import BayesianBinning, RenewalSmoother

FPS = 60.0


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """5 s, 3 channels, piecewise cubic with boundaries at 1.5 s and 3.2 s."""
    rng = np.random.default_rng(0)
    T, L = 300, 3
    X = np.empty((T, L))
    for a, b in [(0, 90), (90, 192), (192, 300)]:
        t = np.arange(b - a)[:, None] / FPS
        c = rng.normal(0, 1, (4, L)) * np.array([0.5, 0.5, 0.5, 0.3])[:, None]
        X[a:b] = c[0] + c[1] * t + c[2] * t ** 2 + c[3] * t ** 3
    X += rng.normal(0, 0.02, X.shape)
    assert np.abs(np.diff(X, axis=0)).max() < np.pi          # angle channels: the reader's unwrap is a no-op
    path = tmp_path_factory.mktemp("rec") / "rec.npz"
    np.savez(path, X=X, dt=1 / FPS, channels=np.array(["a.rx", "a.ry", "b.rx"]))
    return path, X


def run_cli(tmp_path, *argv):
    out = tmp_path / "out.json"
    assert main(["segment", *map(str, argv), "--json", str(out)]) == 0
    return json.loads(out.read_text())


def test_binning_json_contract_and_agreement_with_the_api(recording, tmp_path, capsys):
    path, X = recording
    d = run_cli(tmp_path, path, "--max-boundaries", 20, "--max-segment-s", 2.5, "--noise-sd", 0.03,
                "--order", 3, "--samples", 50)
    T = X.shape[0]
    assert d["T"] == T and d["dt"] == pytest.approx(1 / FPS)
    assert len(d["boundary_prob"]) == T and d["boundary_prob"][0] == 0.0
    assert len(d["posterior_M"]) == 21
    assert sum(d["posterior_M"]) == pytest.approx(1.0)
    assert d["channels"] == ["a.rx", "a.ry", "b.rx"]
    assert d["map_boundary_times"] == pytest.approx([b / FPS for b in d["map_boundaries"]])
    assert d["model"]["order"] == 3 and d["model"]["noise_sd"] == pytest.approx(0.03)
    assert len(d["samples"]) == 50

    model = GaussWishartPoly(dims=3, order=3, dt=1 / FPS, noise_sd=0.03)
    res = BayesianBinning(model, max_boundaries=20, max_segment_len=150).fit(X)
    np.testing.assert_allclose(d["boundary_prob"], res.boundary_prob, atol=1e-12)
    np.testing.assert_allclose(d["posterior_M"], res.posterior_M, atol=1e-12)
    assert d["log_evidence"] == pytest.approx(res.log_evidence, rel=1e-12)
    assert d["map_boundaries"] == res.map_boundaries
    assert res.map_M == 2 and np.allclose(res.map_boundaries, [90, 192], atol=2)

    printed = capsys.readouterr().out
    assert "MAP boundaries (2) [s]: 1.5" in printed and "3.2" in printed


def test_renewal_json(recording, tmp_path):
    path, X = recording
    d = run_cli(tmp_path, path, "--priors", "paper", "--method", "renewal", "--hazard", 0.01, "--max-segment-s", 2.5,
                "--trajectory")
    assert "posterior_M" not in d and d["method"] == "renewal"
    res = RenewalSmoother(GaussWishartPoly(dims=3, dt=1 / FPS), hazard=0.01, max_segment_len=150).fit(X)
    np.testing.assert_allclose(d["boundary_prob"], res.boundary_prob, atol=1e-12)
    assert d["log_evidence"] == pytest.approx(res.log_evidence, rel=1e-12)
    traj = np.array(d["trajectory"])
    assert traj.shape == X.shape and np.median(np.abs(traj - X)) < 0.05


def test_channel_selection_and_bernoulli_model(tmp_path):
    rng = np.random.default_rng(1)
    X = (rng.random((80, 4)) < np.r_[np.full(40, 0.05), np.full(40, 0.6)][:, None]).astype(float)
    path = tmp_path / "events.npz"
    np.savez(path, X=X, dt=0.1, channels=np.array(["o1", "o2", "o3", "o4"]))
    d = run_cli(tmp_path, path, "--model", "bernoulli-beta", "--channels", "o1,o2,o3", "--max-segment-s", 8,
                "--max-boundaries", 10)
    assert d["channels"] == ["o1", "o2", "o3"]
    res = BayesianBinning(BernoulliBeta(dims=3), max_boundaries=10, max_segment_len=80).fit(X[:, :3])
    np.testing.assert_allclose(d["boundary_prob"], res.boundary_prob, atol=1e-12)


def test_impossible_settings_are_reported_not_raised(recording, tmp_path, capsys):
    path, _ = recording
    # 5 s with segments of at most 0.5 s needs >= 9 boundaries
    assert main(["segment", str(path), "--priors", "paper", "--max-segment-s", "0.5", "--max-boundaries", "3",
                 "--quiet"]) == 1
    assert "raise --max-boundaries" in capsys.readouterr().err
    assert main(["segment", str(tmp_path / "nope.npz"), "--quiet"]) == 1
