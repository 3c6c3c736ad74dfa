"""StreamSettings (protocol/settings.py) is the one declaration of a stream's settings: the protocol's schemas and
attributes, the rig's `open` keywords, the CLI's model options and the daemon's resolution all follow it, so a
new setting is one field there (these tests fail if any of them keeps its own list)."""
import argparse
import dataclasses
import inspect

import numpy as np
import pytest

from actseg.client.cli.model_options import add_model_options, model_settings
from actseg.client.rig import AsyncRigPublisher, RigPublisher
from actseg.client.rig_core import RigCore, requested_settings
from actseg.protocol import Open, StreamOpened, StreamSettings, decode, encode
from actseg.protocol import settings as decl
from actseg.protocol.fields import Bool, Float, FloatOrArray, Int, Optional, Str, StrList
from actseg.service.daemon.config import Limits, ModelDefaults
from actseg.service.stream.session import StreamSession
from actseg.service.stream.settings import ResolvedSettings, engine_bytes, resolve_settings, same_settings

DIMS = 3


def sample(name, kind):
    """A valid value other than the default for a setting of this kind (three channels)."""
    inner = kind.inner if isinstance(kind, Optional) else kind
    if name == "granularity":
        return "activities"
    if isinstance(inner, Bool):
        return True
    if isinstance(inner, Int):
        return max(inner.lo + 1, min(inner.hi, DIMS))
    if isinstance(inner, (Float, FloatOrArray)):
        f = inner.scalar if isinstance(inner, FloatOrArray) else inner
        return 0.5 if f.hi <= 1 else max(f.lo, 0.0) + DIMS + 1.5
    if isinstance(inner, StrList):
        return [f"c{i}" for i in range(DIMS)]
    if isinstance(inner, Str):
        return "lab-7"
    raise AssertionError(f"no sample for {name}: {kind}")


def every_setting_set() -> dict:
    """Every wire setting with a non-default value."""
    values = {f.name: sample(f.name, f.metadata["kind"]) for f in decl.FIELDS if f.metadata["kind"] is not None}
    values.update(dims=DIMS, dt=0.01)
    return values


def test_the_messages_schemas_and_attributes_are_the_declaration():
    wire = {f.name for f in decl.FIELDS if f.metadata["kind"] is not None}
    assert wire == set(decl.WIRE_NAMES) and "velocity_prec" not in wire      # a daemon-side setting, never sent
    for cls, head in ((Open, ["stream"]), (StreamOpened, ["stream", "incarnation", "seq"])):
        names = [f.name for f in cls.FIELDS]
        assert names[:len(head)] == head and names[len(head):] == list(decl.WIRE_NAMES)
        assert [f.name for f in dataclasses.fields(cls)] == names
        assert set(inspect.signature(cls.settings).parameters) == {"self"}


def test_a_stream_settings_value_crosses_the_wire_whole():
    values = every_setting_set()
    s = StreamSettings(**values)
    assert all(getattr(s, n) != f.default for n, f in zip(decl.NAMES, decl.FIELDS) if n in values
               and f.default is not dataclasses.MISSING)
    back = decode(encode(Open.of("rig-1", s)))
    assert back.settings() == s and back.channels == values["channels"]
    assert decode(encode(StreamOpened.of("rig-1", 1, 7, s))).settings() == s


def test_the_rig_takes_every_setting_of_the_declaration_and_nothing_else():
    values = every_setting_set()
    dims, dt, channels = values.pop("dims"), values.pop("dt"), values.pop("channels")
    s = requested_settings(dims, dt, channels, **values)
    assert decode(encode(Open.of("r", s))).settings() == StreamSettings(dims, dt, channels, **values)
    assert decode(RigCore.open_message("r", s)).settings() == s
    assert requested_settings(settings=s, lag=2) == s.replace(lag=2)
    with pytest.raises(TypeError, match="unknown stream setting"):
        requested_settings(dims, dt, channels, velocity_prec=2.0)     # not on the wire
    with pytest.raises(TypeError, match="unknown stream setting"):
        requested_settings(dims, dt, channels, lagg=3)
    for cls in (RigPublisher, AsyncRigPublisher):         # no setting spelled out in the signatures
        params = inspect.signature(cls.open).parameters
        assert set(params) & set(decl.NAMES) == {"dims", "dt", "channels"}
        assert any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def test_the_cli_model_options_are_the_declared_flags():
    parser = argparse.ArgumentParser()
    add_model_options(parser)
    dests = {a.dest for a in parser._actions if a.dest != "help"}
    assert dests == set(decl.FLAG_NAMES)
    assert set(model_settings(parser.parse_args([]))) == set(decl.FLAG_NAMES)
    args = parser.parse_args(["--order", "2", "--noise-sd", "0.1,0.2,0.3", "--decimation", "1"])
    got = model_settings(args)
    assert got["order"] == 2 and got["decimation"] == 1 and np.array_equal(got["noise_sd"], [0.1, 0.2, 0.3])
    assert StreamSettings(DIMS, 0.01, **got).order == 2           # the mapping is keyword settings of `open`


def test_resolution_gives_a_value_to_every_setting_the_engine_needs():
    for requested in (StreamSettings(DIMS, 1 / 120), StreamSettings(DIMS, 1 / 120, order=2, lag=7),
                      StreamSettings(DIMS, 1 / 30, granularity="activities")):
        r = resolve_settings(requested, ModelDefaults(), Limits())
        assert isinstance(r, ResolvedSettings) and set(decl.NEEDED_NAMES) <= set(decl.NAMES)
        assert all(getattr(r, n) is not None for n in decl.NEEDED_NAMES)
        for name in decl.WIRE_NAMES:         # what the open named stays
            if getattr(requested, name) is not None:
                assert same_settings(requested.replace(**{name: getattr(r, name)}), requested)
        session = StreamSession("s", r, Limits())
        assert session.opened_message().settings() == r.replace(velocity_prec=1.0) and engine_bytes(r) > 0
    with pytest.raises(ValueError, match="unresolved stream settings: order"):
        r.replace(order=None)


def test_settings_equal_by_value_and_survive_json():
    a = StreamSettings(2, 0.01, ["x", "y"], noise_sd=np.array([0.1, 0.2]), lag=3)
    b = StreamSettings(2, 0.01, ("x", "y"), noise_sd=[0.1, 0.2], lag=3)
    assert a == b and a != b.replace(noise_sd=0.1) and a != b.replace(lag=4)
    assert StreamSettings.from_json(a.to_json()) == a and isinstance(a.channels, tuple)
    r = resolve_settings(a, ModelDefaults(), Limits())
    assert ResolvedSettings.from_json(r.to_json()) == r
