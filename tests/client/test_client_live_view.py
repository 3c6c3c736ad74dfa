"""The live terminal view of `actseg watch` (rendered to a string, as a terminal would show it)."""
import numpy as np
from rich.console import Console

from actseg.client.cli.live_view import LiveView, sparkline
from actseg.client.subscriber import SequenceGap
from actseg.protocol import Boundary, StreamClosed, StreamOpened, Update


def test_sparkline_maps_probabilities_to_bars():
    assert sparkline([0.0, 0.5, 1.0]) == " ▄█"


def test_view_shows_streams_probabilities_boundaries_and_losses():
    view = LiveView()
    view.apply(StreamOpened("rig-1", 1, 0, 3, 1 / 120, lag=30))
    view.apply(Update("rig-1", 1, 1, 0, 30, np.array([0.1, 0.9]), np.zeros(2)))
    view.apply(Boundary("rig-1", 1, 2, "rig-1:96", 96, 0.8, 0.875))
    view.apply(SequenceGap("rig-1", 3, 7))
    view.apply(StreamClosed("rig-1", 1, 8, 2, "close"))
    console = Console(width=140, record=True)
    console.print(view.render("actseg watch"))
    text = console.export_text()
    assert "rig-1" in text and "0.900" in text and "0.80s (0.88)" in text and "closed" in text
    assert view.streams["rig-1"].gaps == 4 and view.streams["rig-1"].last_frame == 1


def test_view_shows_the_standing_events_in_time_order_with_a_count_and_the_profile():
    from actseg.protocol import StreamProfile

    view = LiveView()
    view.apply(StreamOpened("rig-1", 1, 0, 3, 1 / 120, lag=30))
    view.apply(StreamProfile("rig-1", 1, 1, 0, 0, "preset", granularity="movements"))
    # e1 opens late in time but first in messages; e0 is revised twice; e2 is retracted; e3 is still provisional
    view.apply(Boundary("rig-1", 1, 2, "rig-1:e1", 480, 4.0, 0.9, 0, True, True))
    view.apply(Boundary("rig-1", 1, 3, "rig-1:e0", 120, 1.0, 0.6, 0, False, True))
    view.apply(Boundary("rig-1", 1, 4, "rig-1:e0", 132, 1.1, 0.7, 1, False, True))
    view.apply(Boundary("rig-1", 1, 5, "rig-1:e0", 144, 1.2, 0.8, 2, True, True))
    view.apply(Boundary("rig-1", 1, 6, "rig-1:e2", 240, 2.0, 0.5, 0, False, True))
    view.apply(Boundary("rig-1", 1, 7, "rig-1:e2", 240, 2.0, 0.3, 1, True, False))
    view.apply(Boundary("rig-1", 1, 8, "rig-1:e3", 600, 5.0, 0.55, 0, False, True))
    v = view.streams["rig-1"]
    assert [e.id for e in v.standing()] == ["rig-1:e0", "rig-1:e1", "rig-1:e3"]
    assert v.boundary_text() == "3 standing (1 provisional?): 1.20s (0.80), 4.00s (0.90), 5.00s (0.55)?"
    console = Console(width=160, record=True)
    console.print(view.render("actseg watch"))
    text = console.export_text()
    assert "movements preset" in text and "3 standing" in text and "1.00s" not in text and "2.00s" not in text
    view.apply(StreamProfile("rig-1", 1, 9, 1, 1560, "calibrated", granularity="movements", seconds=10.0))
    console = Console(width=160, record=True)
    console.print(view.render("actseg watch"))
    assert "calibrated 10 s" in console.export_text()


def test_view_lists_only_the_latest_events_when_there_are_many():
    view = LiveView()
    for i in range(10):
        view.apply(Boundary("s", 1, i, f"s:e{i}", 120 * i, float(i), 0.9, 0, True, True))
    text = view.streams["s"].boundary_text(shown=3)
    assert text == "10 standing: …, 7.00s (0.90), 8.00s (0.90), 9.00s (0.90)"
