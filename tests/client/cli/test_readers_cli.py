"""`actseg channels FILE`: what a user sees about a capture file."""
from __future__ import annotations


from actseg.client.cli.main import main
from tests.helpers import DATA

AMC86 = DATA / "cmu" / "86_01_excerpt.amc"


def test_channels_command_lists_everything(capsys):
    assert main(["channels", str(AMC86)]) == 0
    out = capsys.readouterr().out
    assert "frames    360" in out
    assert "dt        0.00833333 s (120 Hz)" in out
    assert "duration  3.000 s" in out
    assert "channels  62" in out
    assert "   0  root: tx ty tz rx ry rz" in out
    assert "  26  rhumerus: rx ry rz" in out
    assert "  29  rradius: rx" in out


def test_channels_command_with_selection(capsys):
    assert main(["channels", str(AMC86), "--channels", "arms", "--fps", "60"]) == 0
    out = capsys.readouterr().out
    assert "channels  8 (selected by 'arms')" in out
    assert "duration  6.000 s" in out
    assert "   3  rradius: rx" in out


def test_channels_command_reports_errors(capsys):
    assert main(["channels", str(AMC86), "--channels", "nosuch"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("actseg channels: unknown channel 'nosuch'")
    assert "available channels: root.tx" in err
