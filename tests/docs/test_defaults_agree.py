"""The default max_hypotheses is defined once (service/online/segmenter.py); the places that cannot import the
engine (the CLI's --help is kept free of numba, the wire spec is read by other languages' authors) repeat the
number and must say the same."""
import argparse
import inspect
import re

from actseg.client.cli.model_options import add_model_options
from actseg.service.daemon.config import ModelDefaults
from actseg.service.online import DEFAULT_MAX_HYPOTHESES, OnlineSegmenter
from tests.helpers import REPO



def test_engine_and_daemon_share_the_default():
    assert DEFAULT_MAX_HYPOTHESES == 192
    assert inspect.signature(OnlineSegmenter).parameters["max_hypotheses"].default == DEFAULT_MAX_HYPOTHESES
    assert ModelDefaults().max_hypotheses == DEFAULT_MAX_HYPOTHESES


def test_cli_help_and_spec_state_the_default():
    parser = argparse.ArgumentParser()
    add_model_options(parser)
    action = next(a for a in parser._actions if a.dest == "max_hypotheses")
    assert action.default is None                                   # left out: the daemon's default applies
    assert f"(default {DEFAULT_MAX_HYPOTHESES})" in action.help
    spec = (REPO / "protocol" / "SPEC.md").read_text()
    assert re.search(rf"\| `max_hypotheses` \| int or nil \| daemon default \({DEFAULT_MAX_HYPOTHESES}\) \|", spec)
