"""The live terminal view of `actseg watch` (rendered to a string, as a terminal would show it)."""
import numpy as np
from rich.console import Console

from actseg.client.live_view import LiveView, sparkline
from actseg.client.subscriber import SequenceGap
from actseg.protocol import Boundary, StreamClosed, StreamOpened, Update


def test_sparkline_maps_probabilities_to_bars():
    assert sparkline([0.0, 0.5, 1.0]) == " ▄█"


def test_view_shows_streams_probabilities_boundaries_and_losses():
    view = LiveView()
    view.apply(StreamOpened("rig-1", 0, 3, 1 / 120, lag=30))
    view.apply(Update("rig-1", 1, 0, 30, np.array([0.1, 0.9]), np.zeros(2)))
    view.apply(Boundary("rig-1", 2, "rig-1:96", 96, 0.8, 0.875))
    view.apply(SequenceGap("rig-1", 3, 7))
    view.apply(StreamClosed("rig-1", 8, 2, "close"))
    console = Console(width=140, record=True)
    console.print(view.render("actseg watch"))
    text = console.export_text()
    assert "rig-1" in text and "0.900" in text and "0.80s (0.88)" in text and "closed" in text
    assert view.streams["rig-1"].gaps == 4 and view.streams["rig-1"].last_frame == 1
