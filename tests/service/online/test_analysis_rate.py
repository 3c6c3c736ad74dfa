"""The analysis rate: NaN-aware block means, and a decimated stream against the offline smoother at that rate."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from actseg.protocol import Boundary, Frames, Open, Update
from actseg.service import GaussWishartPoly
from actseg.service.daemon.config import PAPER_DEFAULTS, Limits
from actseg.service.stream.session import StreamSession
from actseg.service.stream.settings import resolve_settings
from actseg.service.offline import RenewalSmoother
from actseg.service.online.decimation import BlockMeans, block_last, block_means, decimation_for
from tests.helpers import DATA


def brute_block_means(X, m):
    rows = []
    for j in range(0, X.shape[0], m):
        block = X[j:j + m]
        row = []
        for c in range(X.shape[1]):
            seen = [v for v in block[:, c] if not np.isnan(v)]
            row.append(sum(seen) / len(seen) if seen else np.nan)
        rows.append(row)
    return np.array(rows)


def test_block_means_against_a_loop_with_missing_values():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(23, 3))
    X[rng.random(X.shape) < 0.3] = np.nan
    X[8:12, 1] = np.nan                       # a channel missing for a whole block
    got = block_means(X, 4)
    assert got.shape == (6, 3)
    np.testing.assert_allclose(got, brute_block_means(X, 4), rtol=0, atol=1e-15)
    assert np.isnan(got[2, 1])


def test_decimation_for_common_rates():
    assert [decimation_for(1 / f, 30.0) for f in (120, 100, 60, 30, 25, 240, 1)] == [4, 3, 2, 1, 1, 8, 1]
    assert decimation_for(1 / 120, 0) == 1 and decimation_for(1 / 120, None) == 1


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 6), st.lists(st.integers(1, 9), min_size=1, max_size=8))
def test_streaming_block_means_equal_the_batch(m, sizes):
    rng = np.random.default_rng(sum(sizes) * 7 + m)
    T = sum(sizes)
    X = rng.normal(size=(T, 2))
    X[rng.random(X.shape) < 0.2] = np.nan
    ts = np.arange(T) * 0.01
    d = BlockMeans(2, m)
    rows, stamps, i = [], [], 0
    for n in sizes:
        a, b = d.push(X[i:i + n], ts[i:i + n])
        rows.append(a)
        stamps.append(b)
        i += n
    a, b = d.flush()
    rows.append(a)
    stamps.append(b)
    np.testing.assert_array_equal(np.vstack(rows), block_means(X, m))
    expected_ts = [ts[min(j + m, T) - 1] for j in range(0, T, m)]
    np.testing.assert_array_equal(np.concatenate(stamps), expected_ts)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.parametrize("case", ["finite", "nan rows", "nan stamps", "huge"])
def test_blocks_completed_by_one_message_equal_the_batch_bit_for_bit(case):
    # the push that completes its block exactly has its own path (a plain sum when the mean is finite)
    rng = np.random.default_rng(len(case))
    m, T = 4, 4000
    X = rng.normal(size=(T, 3)) * 10.0 ** rng.uniform(-4, 4, size=(T, 1))
    ts = np.arange(T) * 0.01
    if case == "nan rows":
        X[rng.random(X.shape) < 0.1] = np.nan
    elif case == "nan stamps":
        ts[rng.random(T) < 0.3] = np.nan
    elif case == "huge":
        X[rng.random(X.shape) < 0.05] = 1e308
    d = BlockMeans(3, m)
    rows, stamps = [], []
    for i in range(T):            # one frame per message, as a live rig sends
        a, b = d.push(X[i:i + 1], ts[i:i + 1])
        rows.append(a)
        stamps.append(b)
    assert sum(r.shape[0] for r in rows) == T // m
    with np.errstate(over="ignore", invalid="ignore"):
        np.testing.assert_array_equal(np.vstack(rows), block_means(X, m))
    np.testing.assert_array_equal(np.concatenate(stamps), block_last(ts, m))


def piecewise(T, dims, dt, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None] * dt
    X = np.zeros((T, dims))
    for start in (0, T // 3, 2 * T // 3):
        X[start:] += rng.normal(size=dims) * 0.6 + rng.normal(size=dims) * 3.0 * (t[start:] - t[start])
    return X + rng.normal(scale=0.01, size=X.shape)


def test_a_decimated_stream_equals_the_offline_smoother_at_its_rate():
    """At a lag covering the whole stream, the last update's q(0..D) is the renewal prior's exact posterior of
    the block means (the offline smoother at the analysis rate), and boundaries name input frames j*m."""
    dt, m, dims, T = 1 / 120, 4, 2, 203           # 51 analysis frames, the last one partial
    X = piecewise(T, dims, dt)
    A = block_means(X, m)
    n = A.shape[0]
    msg = Open("s", dims, dt, order=2, noise_sd=0.05, coef_var=160.0, hazard=0.05, lag=n - 1,
               max_hypotheses=4096, decimation=m, all_lags=True)
    limits = Limits()
    s = StreamSession("s", resolve_settings(msg.settings(), PAPER_DEFAULTS, limits), limits)
    assert s.step == m and s.dt_analysis == dt * m
    out = []
    for i in range(0, T, 5):
        out.extend(s.process(Frames("s", i, np.arange(i, min(i + 5, T)) * dt, X[i:i + 5])).published)
    out.extend(s.close())
    updates = [u for u in out if isinstance(u, Update)]
    frames = np.concatenate([u.frame + np.arange(u.p.shape[0]) * u.step for u in updates])
    np.testing.assert_array_equal(frames, np.arange(n) * m)
    q_last = updates[-1].p[-1]
    model = GaussWishartPoly(dims=dims, order=2, dt=dt * m, coef_var=160.0, noise_sd=0.05)
    offline = RenewalSmoother(model, hazard=0.05, max_segment_len=n).fit(A).boundary_prob
    assert abs(q_last[-1] - 1.0) < 1e-12          # frame 0 starts a segment (the smoother leaves it at 0)
    np.testing.assert_allclose(q_last[::-1][1:], offline[1:], rtol=0, atol=1e-9)
    events = [b for b in out if isinstance(b, Boundary)]
    assert events and all(b.frame % m == 0 and abs(b.time - b.frame * dt) < 1e-12 for b in events)


def test_replay_local_and_offline_segment_agree_at_the_same_analysis_rate(tmp_path):
    """`segment --profile` (renewal smoother on the block means at the profile's 30 Hz) and `replay --local` of the
    same 120 Hz excerpt with the same profile: the last update's q(0..D), D covering the whole excerpt, is the
    offline boundary posterior, frame for frame."""
    import json
    import subprocess
    import sys

    from actseg.service.calibration.granularity import preset

    amc = DATA / "cmu" / "86_01_excerpt.amc"
    prof = tmp_path / "p.toml"
    preset("movements").save(prof)
    cli = [sys.executable, "-m", "actseg.client.cli"]
    seg_json, lines = tmp_path / "seg.json", tmp_path / "local.jsonl"
    common = [str(amc), "--channels", "arms", "--profile", str(prof)]
    subprocess.run([*cli, "segment", *common, "--json", str(seg_json), "--quiet"], check=True, capture_output=True)
    offline = json.loads(seg_json.read_text())
    n = offline["T"]
    assert offline["dt"] == 4 / 120 and n == 90                 # 360 frames at 120 Hz, analysed at 30 Hz
    subprocess.run([*cli, "replay", *common, "--local", "--jsonl", str(lines), "--all-lags", "--lag", str(n - 1),
                    "--max-hypotheses", "4096", "--batch", "7", "--quiet"], check=True, capture_output=True)
    updates = [json.loads(x) for x in lines.read_text().splitlines() if '"type": "update"' in x]
    assert [u["frame"] for u in updates] == list(range(0, 360, 4))
    q_last = np.asarray(updates[-1]["q"])
    np.testing.assert_allclose(q_last[::-1][1:], np.asarray(offline["boundary_prob"])[1:], rtol=0, atol=1e-9)
