"""`actseg calibrate`, `actseg segment --auto/--profile/--granularity`, `actseg replay --profile` on the committed
10 s CMU 14_14 arms excerpt (30 Hz): files, JSON contracts, agreement with the Python API, rate handling, errors."""
import json
import tomllib

import numpy as np
import pytest

from actseg.client.cli.main import main
from actseg.service.calibration import Profile
from actseg.service.offline import RenewalSmoother
from tests.helpers import DATA

EXCERPT = DATA / "evaluation" / "14_14_arms_30hz.npz"
FAST = ["--orders", "3", "--refine-evals", "30"]


@pytest.fixture(scope="module")
def excerpt():
    with np.load(EXCERPT) as d:
        return d["X"].astype(float), float(d["dt"]), [str(c) for c in d["channels"]]


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cal")
    prof, js = tmp / "me.toml", tmp / "me.json"
    assert main(["calibrate", str(EXCERPT), "--out", str(prof), "--json", str(js), "--quiet", *FAST]) == 0
    return prof, json.loads(js.read_text())


def test_calibrate_writes_a_profile_and_the_surface(calibrated, excerpt):
    path, report = calibrated
    X, dt, channels = excerpt
    raw = tomllib.loads(path.read_text())
    assert raw["profile"]["granularity"] == "movements" and raw["model"]["order"] == 3
    assert raw["channels"] == channels and len(raw["model"]["noise_sd"]) == 8
    assert raw["model"]["fps"] == pytest.approx(30.0)
    assert raw["provenance"]["input"] == str(EXCERPT) and raw["provenance"]["frames"] == 300
    grid = np.asarray(raw["evidence"]["grid"]["log_evidence"])
    assert grid.shape == (1, 7, 6)                                    # orders x noise grid x coef_var grid
    assert raw["provenance"]["log_evidence"] >= grid.max()            # refinement never loses to the grid
    assert report["profile"]["order"] == 3 and report["fits"][0]["refined"]
    p = Profile.load(path)
    assert p.name == "me" and all(1e-3 < v < 2e-2 for v in p.noise_sd)


def test_segment_with_the_profile_equals_the_api(calibrated, excerpt, tmp_path):
    path, _ = calibrated
    X, dt, _ = excerpt
    out = tmp_path / "s.json"
    assert main(["segment", str(EXCERPT), "--profile", str(path), "--json", str(out), "--quiet"]) == 0
    d = json.loads(out.read_text())
    p = Profile.load(path)
    assert d["method"] == "renewal" and d["hazard"] == pytest.approx(p.hazard(dt))
    # the band: the prior tail (1 + 299/30) (29/30)^L <= 1e-3 at L = 275 frames of 300 (not the profile's 4 s)
    assert d["max_segment_len"] == 275 and d["band"]["chosen_by"] == "prior tail" and d["cap_reached"] is None
    assert d["profile"]["order"] == 3 and d["decimation"] == 1
    res = RenewalSmoother(p.model(8, dt), hazard=p.hazard(dt), max_segment_len=275).fit(X)
    np.testing.assert_allclose(d["boundary_prob"], res.boundary_prob, atol=1e-12)
    assert d["log_evidence"] == pytest.approx(res.log_evidence, rel=1e-12)
    # an explicit option still wins over the profile
    assert main(["segment", str(EXCERPT), "--profile", str(path), "--order", "1", "--json", str(out), "--quiet"]) == 0
    assert json.loads(out.read_text())["model"]["order"] == 1


def test_segment_decimates_to_the_profile_rate(calibrated, excerpt, tmp_path):
    path, _ = calibrated
    X, dt, channels = excerpt
    fast = tmp_path / "120hz.npz"
    np.savez(fast, X=np.repeat(X, 4, axis=0), dt=dt / 4, channels=np.array(channels))
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["segment", str(fast), "--profile", str(path), "--json", str(a), "--quiet"]) == 0
    assert main(["segment", str(EXCERPT), "--profile", str(path), "--json", str(b), "--quiet"]) == 0
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    assert da["decimation"] == 4 and da["T"] == 300 and da["dt"] == pytest.approx(dt)
    np.testing.assert_allclose(da["boundary_prob"], db["boundary_prob"], atol=1e-12)


def test_segment_auto_in_one_step(tmp_path, capsys):
    out, prof = tmp_path / "auto.json", tmp_path / "auto.toml"
    assert main(["segment", str(EXCERPT), "--auto", *FAST, "--json", str(out), "--save-profile", str(prof)]) == 0
    text = capsys.readouterr().out
    assert "log evidence by order" in text and "renewal smoother" in text
    d = json.loads(out.read_text())
    assert d["calibration"]["orders"] == [3] and d["profile"]["granularity"] == "movements"
    # movement level on this excerpt: ~2 boundaries per second (the labels have 2 activity changes in 10 s)
    assert 10 < d["expected_boundaries"] < 40
    p = Profile.load(prof)
    assert p.provenance["log_evidence"] == pytest.approx(d["calibration"]["log_evidence"])
    assert d["profile"]["noise_sd"] == pytest.approx(p.noise_sd)


def test_segment_activities(tmp_path, excerpt):
    X, dt, _ = excerpt
    out = tmp_path / "act.json"
    assert main(["segment", str(EXCERPT), "--granularity", "activities", "--json", str(out), "--quiet"]) == 0
    d = json.loads(out.read_text())
    assert d["profile"]["granularity"] == "activities" and d["model"]["order"] == 0
    np.testing.assert_allclose(d["profile"]["noise_sd"], X.std(axis=0), rtol=1e-6)
    # activity level: the two label changes of this excerpt (3.8 s, 8.7 s), each found within 0.25 s
    times = np.asarray(d["map_boundary_times"])
    assert len(times) == 2 and np.all(np.abs(times - [3.8, 8.7]) <= 0.25)


def test_replay_with_a_profile_equals_explicit_options(calibrated, tmp_path):
    path, _ = calibrated
    p = Profile.load(path)
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    assert main(["replay", str(EXCERPT), "--local", "--jsonl", str(a), "--profile", str(path), "--quiet"]) == 0
    explicit = ["--order", "3", "--noise-sd", ",".join(repr(v) for v in p.noise_sd), "--coef-var", repr(p.coef_var),
                "--hazard", repr(p.hazard(1 / 30))]
    assert main(["replay", str(EXCERPT), "--local", "--jsonl", str(b), "--quiet", *explicit]) == 0
    # equal in every field but the incarnation (each replay opens its stream afresh)
    rows_a, rows_b = ([{k: v for k, v in json.loads(x).items() if k != "incarnation"}
                       for x in f.read_text().splitlines()] for f in (a, b))
    assert rows_a == rows_b and len(rows_a) >= 300


@pytest.mark.parametrize("argv, message", [
    (["--auto", "--profile", "x.toml"], "not both"),
    (["--profile", "/nonexistent/p.toml"], "no such profile"),
    (["--granularity", "activities", "--model", "bernoulli-beta"], "gauss-wishart"),
])
def test_segment_errors(argv, message, capsys):
    assert main(["segment", str(EXCERPT), "--quiet", *argv]) == 1
    assert message in capsys.readouterr().err
