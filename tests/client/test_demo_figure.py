"""The demo's collector keeps what the daemon published on the stream's analysis grid, and the figure plots the
events' windowed probability (what the legend says), the human label changes and the events on one time base."""
import numpy as np
import pytest

from actseg.client.demo.collector import StreamResults, window_frames, windowed_probability
from actseg.protocol import Boundary, StreamOpened, Update


def test_updates_of_a_decimated_stream_land_on_the_analysis_grid():
    r = StreamResults(40, 1 / 120)
    r.apply(StreamOpened("s", 1, 0, 2, 1 / 120, lag=2, decimation=4))
    # two updates of 5 analysis frames each: input frames 0..19 and 20..39
    r.apply(Update("s", 1, 1, 0, 2, np.arange(5) / 10, np.zeros(5), step=4))
    r.apply(Update("s", 1, 2, 20, 2, np.arange(5, 10) / 10, np.zeros(5), step=4))
    assert r.step == 4 and r.q_lag.size == 10 and r.frames_published == 40
    assert r.q_lag.tolist() == pytest.approx(np.arange(10) / 10)
    prob = r.boundary_probability()            # P(analysis frame a starts a segment) = q_{a+D}(D)
    assert prob[:8].tolist() == pytest.approx(np.arange(2, 10) / 10) and np.isnan(prob[8:]).all()
    assert r.analysis_times(1 / 120)[:3].tolist() == pytest.approx([0.0, 4 / 120, 8 / 120])
    assert r.q_now() == pytest.approx(0.9)


def test_windowed_probability_is_the_events_span_mass():
    prob = np.array([0.0, 0.2, 0.3, 0.1, 0.0, 0.9, 0.4, np.nan, np.nan])
    w = windowed_probability(prob, 3)           # [a-1, a+1], clipped at 1
    assert w[:7].tolist() == pytest.approx([0.2, 0.5, 0.6, 0.4, 1.0, 1.0, 1.0])
    assert w[7] == pytest.approx(0.4) and np.isnan(w[8])
    assert window_frames(0.5, 1 / 30, 45) == 15 and window_frames(0.5, 1 / 30, 5) == 6


def test_the_figure_draws_labels_events_and_the_windowed_p(tmp_path):
    pytest.importorskip("matplotlib")
    from actseg.client.demo.collector import BoundaryRecord
    from actseg.client.demo.figure import plot_demo

    dt = 1 / 120
    X = np.sin(np.linspace(0, 20, 1200))[:, None] * np.ones((1, 8)) * 0.5
    channels = ["rhumerus.rx", "rhumerus.ry", "rhumerus.rz", "rradius.rx",
                "lhumerus.rx", "lhumerus.ry", "lhumerus.rz", "lradius.rx"]
    ta = np.arange(300) * 4 * dt
    wp = np.where(np.abs(ta - 4.0) < 0.25, 1.0, 0.0)
    wp[-45:] = np.nan
    events = [BoundaryRecord(480, 4.0, 0.97), BoundaryRecord(1080, 9.0, 0.6, final=False)]
    out = tmp_path / "demo.png"
    plot_demo(out, X, dt, channels, windowed_p_times=ta, windowed_p=wp, boundaries=events,
              segments=[(0.0, 4.1, 1), (4.1, 10.0, 5)], actions={1: "jumping jacks", 5: "arm circles"},
              lag_s=1.5, title="t", subtitle="s")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
