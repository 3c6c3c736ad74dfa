"""A stream's settings, declared once: `StreamSettings`.

Each setting is one dataclass field with its Python type, its default and, in its metadata, its wire kind
(protocol/fields.py; None: kept by the daemon, never sent), a one-line doc and what else needs it: ``model`` (a
model setting: naming one fixes the stream's model), ``needed`` (the engine needs a value: never None once
resolved), ``flag`` (the stream commands have a CLI option for it). The settings part of the `open` and
`stream_opened` schemas, their attributes, the rig's `open()` keywords, the CLI's model options and the
daemon's resolution all come from this declaration, so a new setting is one field here (SPEC.md documents it).

In `open`, a setting left nil takes the daemon's default ([model] in its config). Built in: a stream that names
no model setting and no profile starts on the granularity's preset (movements) at the analysis rate and
calibrates itself on its first seconds; lag 1.5 s of analysis frames, max_hypotheses 192. `stream_opened`
carries the values the stream starts with (nu stays nil when the model's default applies).
"""
from __future__ import annotations

import dataclasses
from dataclasses import MISSING, dataclass, field
from typing import Any

import numpy as np

from actseg.protocol import limits
from actseg.protocol.errors import ErrorCode, ProtocolError
from actseg.protocol.fields import (CHANNEL, COUNTER, DIMS, LAG, NAME, Array, Bool, Field, Float, FloatOrArray, Int,
                                    Optional, StrList)

NOISE_SD = FloatOrArray(scalar=Float(0.0, lo_open=True),
                        array=Array(dtypes=("<f8",), ndims=(1,), max_rows=limits.MAX_DIMS))


def _setting(kind, doc: str, default: Any = MISSING, *, model: bool = False, needed: bool = False,
             flag: bool = False):
    return field(default=default, metadata={"kind": kind, "doc": doc, "model": model, "needed": needed,
                                            "flag": flag})


def _same(x, y) -> bool:
    if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
        return np.array_equal(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    return x == y


@dataclass(frozen=True, slots=True, eq=False)
class StreamSettings:
    """What a stream is opened with (None: the daemon decides, see service/stream/settings.py). Equal when every
    setting is (per-channel noise scales compared by value)."""
    dims: int = _setting(DIMS, "L, values per frame")
    dt: float = _setting(Float(limits.MIN_DT, limits.MAX_DT), "seconds between input frames")
    channels: tuple = _setting(StrList(item=CHANNEL, max_items=limits.MAX_DIMS),
                               "channel names (none, or one per value)", ())
    order: int | None = _setting(Optional(inner=Int(0, limits.MAX_ORDER)), "polynomial order of a segment's mean",
                                 None, model=True, needed=True, flag=True)
    noise_sd: float | np.ndarray | None = _setting(Optional(inner=NOISE_SD),
                                                   "noise s.d. per analysis frame, one or one per channel", None,
                                                   model=True, needed=True, flag=True)
    coef_var: float | None = _setting(Optional(inner=Float(0.0, lo_open=True)),
                                      "prior variance of the polynomial coefficients relative to the noise", None,
                                      model=True, needed=True, flag=True)
    nu: float | None = _setting(Optional(inner=Float(0.0, lo_open=True)),
                                "Wishart degrees of freedom (None: the model's L + 2)", None, model=True, flag=True)
    hazard: float | None = _setting(Optional(inner=Float(0.0, 1.0, lo_open=True, hi_open=True)),
                                    "P(a segment ends after an analysis frame)", None, model=True, needed=True,
                                    flag=True)
    lag: int | None = _setting(Optional(inner=LAG), "D, analysis frames: updates carry q(D)", None, needed=True,
                               flag=True)
    max_hypotheses: int | None = _setting(Optional(inner=Int(0, limits.MAX_HYPOTHESES)),
                                          "run-length hypotheses kept (0: exact filtering)", None, needed=True,
                                          flag=True)
    all_lags: bool = _setting(Bool(), "updates carry q(0..D) instead of q(D)", False)
    first_counter: int = _setting(COUNTER, "the source counter of the stream's frame 0", 0)
    profile: str | None = _setting(Optional(inner=NAME), "a calibrated profile by name", None)
    granularity: str | None = _setting(Optional(inner=NAME), "what a segment is: movements or activities", None,
                                       needed=True)
    decimation: int | None = _setting(Optional(inner=Int(1, limits.MAX_DECIMATION)),
                                      "input frames per analysis frame (None: about 30 Hz; 1: as they arrive)",
                                      None, needed=True, flag=True)
    calibrate: bool | None = _setting(Optional(inner=Bool()),
                                      "calibrate on the stream's own frames (None: when no model setting and no "
                                      "profile is named)", None, needed=True)
    velocity_prec: float = _setting(None, "a profile's zero-velocity prior (1: the paper's)", 1.0, model=True,
                                    needed=True)

    def __post_init__(self):
        if type(self.channels) is not tuple:
            object.__setattr__(self, "channels", tuple(self.channels))
        if isinstance(self.noise_sd, (list, tuple)):
            object.__setattr__(self, "noise_sd", np.asarray(self.noise_sd, dtype=float))

    def __eq__(self, other):
        if not isinstance(other, StreamSettings):
            return NotImplemented
        return all(_same(getattr(self, n), getattr(other, n)) for n in NAMES)

    __hash__ = None

    def replace(self, **changes) -> "StreamSettings":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return {n: getattr(self, n) for n in NAMES}

    def wire_values(self) -> dict[str, Any]:
        """The settings `open` and `stream_opened` carry, as their attributes hold them (channels a list)."""
        out = {n: getattr(self, n) for n in WIRE_NAMES}
        out["channels"] = list(self.channels)
        return out

    def to_json(self) -> dict[str, Any]:
        """JSON-able (checkpoints, recordings): arrays as lists; from_json reads it back."""
        out = self.to_dict()
        out["channels"] = list(self.channels)
        if isinstance(self.noise_sd, np.ndarray):
            out["noise_sd"] = self.noise_sd.tolist()
        return out

    @classmethod
    def from_json(cls, d: dict):
        """The settings of to_json (a noise_sd list is per channel); names not given take their defaults."""
        return cls(**{n: v for n, v in d.items() if n in NAMES})

    def check(self) -> None:
        """The cross-field checks of the protocol (ProtocolError)."""
        check_settings(self)


FIELDS = dataclasses.fields(StreamSettings)
NAMES = tuple(f.name for f in FIELDS)
WIRE_NAMES = tuple(f.name for f in FIELDS if f.metadata["kind"] is not None)
MODEL_NAMES = tuple(f.name for f in FIELDS if f.metadata["model"] and f.metadata["kind"] is not None)
FLAG_NAMES = tuple(f.name for f in FIELDS if f.metadata["flag"])
NEEDED_NAMES = tuple(f.name for f in FIELDS if f.metadata["needed"])
DOCS = {f.name: f.metadata["doc"] for f in FIELDS}


def _wire_field(f: dataclasses.Field) -> Field:
    if f.default is MISSING:
        return Field(f.name, f.metadata["kind"])
    return Field(f.name, f.metadata["kind"], False, list(f.default) if type(f.default) is tuple else f.default)


#: The settings part of the `open` and `stream_opened` schemas, in canonical order.
WIRE_FIELDS = tuple(_wire_field(f) for f in FIELDS if f.metadata["kind"] is not None)


def message_attributes() -> list[tuple[str, Any, Any]]:
    """(name, annotation, dataclass default or field) of each wire setting: the flat attributes of `open` and
    `stream_opened` (channels a list there, as decoded)."""
    out = []
    for f in FIELDS:
        if f.metadata["kind"] is None:
            continue
        if f.default is MISSING:
            out.append((f.name, f.type, MISSING))
        elif type(f.default) is tuple:
            out.append((f.name, "list", field(default_factory=list)))
        else:
            out.append((f.name, f.type, f.default))
    return out


def check_names(names) -> None:
    """TypeError naming any setting that `open` does not have."""
    unknown = sorted(set(names) - set(WIRE_NAMES))
    if unknown:
        raise TypeError(f"unknown stream setting{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} (known: "
                        f"{', '.join(WIRE_NAMES)})")


def check_settings(m) -> None:
    """Cross-field checks of the settings of a message (or a StreamSettings), after each field passed its own."""
    if m.channels and len(m.channels) != m.dims:
        raise ProtocolError(ErrorCode.BAD_ARRAY, f"{len(m.channels)} channel names for dims={m.dims}")
    if len(set(m.channels)) != len(m.channels):
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, "channel names must be unique")
    if isinstance(m.noise_sd, np.ndarray) and m.noise_sd.shape != (m.dims,):
        raise ProtocolError(ErrorCode.BAD_ARRAY, f"noise_sd has {m.noise_sd.shape[0]} values for dims={m.dims}")
    if m.nu is not None and not m.nu > m.dims - 1:
        raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"nu={m.nu} must exceed dims-1={m.dims - 1}")
