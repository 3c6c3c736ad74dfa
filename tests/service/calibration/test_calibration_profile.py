"""Profiles: TOML round trip (exact floats), the tiny TOML writer against tomllib, names and the search path,
load_profile's settings, rate checks, errors."""
import math
import tomllib

import numpy as np
import pytest

from actseg.service import GaussWishartPoly
from actseg.service.online import DEFAULT_MAX_HYPOTHESES
from actseg.service.calibration import Profile, ProfileError, find_profile, load_profile, preset
from actseg.service.calibration import toml_writer
from actseg.service.calibration.evidence import coefficient_precision


def make_profile(**kw):
    base = dict(granularity="movements", order=3, noise_sd=[0.004315347147170794, 0.1, 1e-05], coef_var=69744.4561932,
                nu=7.5, velocity_prec=10.0, fps=30.0, mean_segment_s=1.0, max_segment_s=4.0, lag=15,
                channels=["a.rx", "b ry", 'c"q'], name="me",
                provenance={"input": "x.npz", "log_evidence": 4445.3038653448, "evaluations": 362},
                evidence={"orders": [2, 3], "grid": {"log_evidence": [[[1.5, -math.inf], [2.0, 3.0]]]}})
    base.update(kw)
    return Profile(**base)


def test_round_trip_is_exact(tmp_path):
    p = make_profile()
    path = p.save(tmp_path / "me.toml")
    q = Profile.load(path)
    assert q.to_toml_dict() == p.to_toml_dict()
    assert q.noise_sd == p.noise_sd and q.coef_var == p.coef_var     # floats written with repr: bit-exact
    assert q.evidence["grid"]["log_evidence"][0][0][1] == -math.inf
    assert q.channels == ["a.rx", "b ry", 'c"q']


def test_writer_matches_tomllib():
    data = {"top": 1, "s": 'a "quoted" \\ back\tslash', "f": [1e-05, 3.0, 1e16, -0.0], "b": True,
            "nested": {"x": [[1, 2], [3]], "deeper": {"y": "z"}}, "none": None, "empty": {}, "weird key": 2}
    back = tomllib.loads(toml_writer.dumps(data, header="two\nlines"))
    assert back == {"top": 1, "s": 'a "quoted" \\ back\tslash', "f": [1e-05, 3.0, 1e16, -0.0], "b": True,
                    "nested": {"x": [[1, 2], [3]], "deeper": {"y": "z"}}, "weird key": 2}
    assert math.isnan(tomllib.loads(toml_writer.dumps({"v": float("nan")}))["v"])


def test_model_and_segmenter_from_profile():
    p = make_profile()
    m = p.model(3, 1 / 30)
    assert isinstance(m, GaussWishartPoly) and m.order == 3 and m.nu == 7.5
    np.testing.assert_array_equal(m.noise_sd, p.noise_sd)
    np.testing.assert_array_equal(m.coef_prec, coefficient_precision(3, p.coef_var, 10.0))
    assert m.coef_prec[1, 1] == pytest.approx(10 / p.coef_var) and m.coef_prec[2, 2] == pytest.approx(1 / p.coef_var)
    seg = p.segmenter(3, 1 / 30)
    assert seg.lag == 15 and seg.max_hypotheses == DEFAULT_MAX_HYPOTHESES     # the profile leaves it to the engine
    assert seg.hazard.h == pytest.approx((1 / 30) / 1.0)
    with pytest.raises(ProfileError, match="3 channels"):
        p.model(4)


def test_settings_have_the_protocol_names():
    s = make_profile().settings()
    for key in ("order", "noise_sd", "coef_var", "nu", "hazard", "lag", "max_hypotheses"):
        assert key in s
    assert s["hazard"] == pytest.approx(1 / 30) and s["dt"] == pytest.approx(1 / 30)
    assert isinstance(s["noise_sd"], np.ndarray) and s["velocity_prec"] == 10.0
    assert s["max_segment_len"] == 120 and s["granularity"] == "movements"
    shared = make_profile(noise_sd=0.05, channels=[]).settings(dims=4)
    assert shared["noise_sd"] == 0.05


def test_names_search_path_and_presets(tmp_path, monkeypatch):
    monkeypatch.setenv("ACTSEG_PROFILE_DIR", str(tmp_path))
    make_profile(name=None).save(tmp_path / "lab.toml")
    s = load_profile("lab")
    assert s["profile"] == "lab" and s["order"] == 3
    assert load_profile(str(tmp_path / "lab.toml"))["coef_var"] == pytest.approx(69744.4561932)
    mov = load_profile("movements")
    assert mov["fps"] == 30.0 and mov["hazard"] == pytest.approx(1 / 30) and mov["granularity"] == "movements"
    assert preset("movements").check_rate(1 / 120)[0] == 4
    act = find_profile("activities")
    assert act.order == 0 and act.hazard(1 / 120) == pytest.approx(1 / 600) and act.fps is None
    assert load_profile("activities")["hazard"] is None            # rate-free: dt / mean_segment_s per stream
    assert act.check_rate(1 / 120) == (1, None)
    with pytest.raises(ProfileError, match="not found"):
        load_profile("nonexistent-profile")
    with pytest.raises(ProfileError, match="no such"):
        load_profile(str(tmp_path / "missing.toml"))


def test_rate_check():
    p = make_profile()
    assert p.check_rate(1 / 30) == (1, None)
    k, msg = p.check_rate(1 / 120)
    assert k == 4 and "decimating" in msg
    k, msg = p.check_rate(1 / 100)
    assert k == 0 and "not an integer" in msg


@pytest.mark.parametrize("text, match", [
    ("[model]\norder = 3\nnoise_sd = [-1.0]\n", "noise_sd"),
    ("[profile]\ngranularity = \"gestures\"\n", "granularity"),
    ("[profile]\nversion = 99\n", "newer"),
    ("[model]\nmodel = \"bernoulli_beta\"\n", "not supported"),
    ("[modle]\norder = 3\n", "unknown"),
    ("[model\n", "not valid TOML"),
    ("channels = [\"a\", \"b\"]\n[model]\nnoise_sd = [0.1, 0.2, 0.3]\n", "3 noise_sd values for 2 channels"),
])
def test_malformed_profiles(text, match):
    with pytest.raises(ProfileError, match=match):
        Profile.loads(text)


def test_stream_settings_for_a_live_stream(tmp_path, monkeypatch):
    from actseg.service.calibration import stream_settings

    monkeypatch.setenv("ACTSEG_PROFILE_DIR", str(tmp_path))
    make_profile().save(tmp_path / "lab.toml")
    s = stream_settings("lab", dims=3, dt=1 / 30)
    assert s["hazard"] == pytest.approx(1 / 30) and s["velocity_prec"] == 10.0 and s["noise_sd"].shape == (3,)
    with pytest.raises(ProfileError, match="not an integer|decimat|calibrate one"):
        stream_settings("lab", dims=3, dt=1 / 120)
    with pytest.raises(ProfileError, match="channels"):
        stream_settings("lab", dims=5, dt=1 / 30)
    with pytest.raises(ProfileError, match="not activities"):
        stream_settings("lab", dims=3, dt=1 / 30, granularity="activities")
    act = stream_settings(None, dims=4, dt=1 / 120, granularity="activities")
    assert act["order"] == 0 and act["hazard"] == pytest.approx(1 / 600) and act["noise_sd"] == 0.4
