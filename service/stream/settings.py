"""What a stream runs with: the settings its `open` asked for, resolved.

``resolve_settings`` takes the requested StreamSettings (protocol/settings.py) and returns a ResolvedSettings:
the open's values, then a named profile's, then (no model setting given anywhere) the granularity's preset, then
the daemon's [model] defaults and the paper's priors. A ResolvedSettings has a value for every setting the engine
needs (``needed`` in the declaration); ``engine_bytes``, ``same_settings`` and ``model_key`` read it.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from actseg.protocol import ErrorCode
from actseg.protocol.limits import MAX_COUNTER
from actseg.protocol.settings import FIELDS, MODEL_NAMES, NEEDED_NAMES, StreamSettings
from actseg.service.calibration.granularity import preset
from actseg.service.calibration.lookup import find_profile
from actseg.service.calibration.profile import ProfileError
from actseg.service.models.gauss_wishart_poly import slot_capacity
from actseg.service.online.decimation import decimation_for
from actseg.service.stream import self_calibration as selfcal
from actseg.service.stream.defaults import ModelDefaults, StreamLimits
from actseg.service.stream.errors import SessionError

#: The model settings an open may fix (order .. hazard): naming any of them fixes the stream's model.
MODEL_KEYS = MODEL_NAMES
#: The model a stream runs with (what a calibration replaces): MODEL_KEYS and a profile's velocity_prec.
MODEL_SETTINGS = tuple(f.name for f in FIELDS if f.metadata["model"])
# The paper's priors (Endres et al. 2011), for streams that fix some model settings and leave others nil.
PAPER_ORDER, PAPER_NOISE_SD, PAPER_COEF_VAR, PAPER_MEAN_SEGMENT_S = 3, 0.05, 160.0, 1.0
CALIBRATION_ORDER = max(selfcal.ONLINE_FIT["orders"])
PROFILE_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")


@dataclass(frozen=True, slots=True, eq=False)
class ResolvedSettings(StreamSettings):
    """StreamSettings with a value for every setting the engine needs (nu may stay None: the model's L + 2)."""

    def __post_init__(self):
        StreamSettings.__post_init__(self)
        missing = [n for n in NEEDED_NAMES if getattr(self, n) is None]
        if missing:
            raise ValueError(f"unresolved stream settings: {', '.join(missing)}")

    @property
    def dt_analysis(self) -> float:
        """Seconds between analysis frames (the engine's dt)."""
        return self.dt * self.decimation


def _profile_error(msg: str) -> SessionError:
    return SessionError(ErrorCode.BAD_SETTINGS, msg)


def resolve_settings(requested: StreamSettings, defaults: ModelDefaults, limits: StreamLimits) -> ResolvedSettings:
    """The settings a stream will run with: `open`'s values, then a named profile's, then (no model setting
    given anywhere) the granularity's preset, then the daemon's [model] defaults and the paper's priors.
    Refusals are SessionErrors (BAD_SETTINGS, LIMIT_EXCEEDED).

    dt stays the input's frame interval; the engine runs at dt * decimation (the analysis rate), and hazard and
    lag are per analysis frame."""
    s = requested.to_dict()
    if s["first_counter"] >= MAX_COUNTER:
        raise SessionError(ErrorCode.OUT_OF_RANGE, f"first_counter {s['first_counter']} leaves no counter for a "
                           f"frame: a stream's next counter must stay at most {MAX_COUNTER} (2^63-1)")
    s["velocity_prec"] = 1.0
    dt = s["dt"]
    prof = None
    if requested.profile is not None:
        # a peer may only name profiles, never paths on the daemon's host
        if not PROFILE_NAME.fullmatch(requested.profile):
            raise _profile_error(f"profile {requested.profile!r}: a name of letters, digits, '_' and '-' (profiles "
                                 "live in the daemon's profile directory)")
        try:
            prof = find_profile(requested.profile)
        except ProfileError as exc:
            raise _profile_error(str(exc)) from None
        if requested.granularity is not None and prof.granularity != requested.granularity:
            raise _profile_error(f"profile {prof.name!r} is for {prof.granularity}, not {requested.granularity}")
    if s["decimation"] is None:
        if prof is not None and prof.fps is not None:
            k, message = prof.check_rate(dt)
            if k == 0:
                raise _profile_error(f"profile {prof.name!r}: {message}; calibrate one at a rate this stream's "
                                     f"{1 / dt:g} Hz divides into (actseg calibrate --analysis-fps)")
            s["decimation"] = k
        else:
            s["decimation"] = decimation_for(dt, defaults.analysis_fps)
    dta = dt * s["decimation"]
    if prof is not None and prof.fps is not None and prof.check_rate(dta)[0] != 1:
        raise _profile_error(f"profile {prof.name!r} belongs to {prof.fps:g} Hz; this stream is analysed at "
                             f"{1 / dta:g} Hz (decimation {s['decimation']})")
    given = any(s[k] is not None for k in MODEL_KEYS)
    fixed_by_daemon = any(getattr(defaults, k) is not None for k in MODEL_KEYS)
    granularity = s["granularity"] or (prof.granularity if prof is not None else defaults.granularity)
    if granularity not in ("movements", "activities"):
        raise _profile_error(f"granularity must be movements or activities, not {granularity!r}")
    s["granularity"] = granularity
    base = None
    if prof is not None:
        try:
            base = prof.stream_settings(s["dims"], dta)
        except ProfileError as exc:
            raise _profile_error(str(exc)) from None
    elif not given and not fixed_by_daemon:
        base = preset(granularity).stream_settings(s["dims"], dta)
    if base is not None:
        for name in MODEL_KEYS + ("lag", "max_hypotheses"):
            if s[name] is None and getattr(base, name) is not None:
                s[name] = getattr(base, name)
        s["velocity_prec"] = float(base.velocity_prec)
    for name, paper in (("order", PAPER_ORDER), ("noise_sd", PAPER_NOISE_SD), ("coef_var", PAPER_COEF_VAR),
                        ("hazard", min(0.5, dta / PAPER_MEAN_SEGMENT_S))):
        if s[name] is None:
            s[name] = getattr(defaults, name) if getattr(defaults, name) is not None else paper
    if s["nu"] is None and defaults.nu is not None:
        s["nu"] = defaults.nu
    if s["lag"] is None:
        s["lag"] = defaults.lag if defaults.lag is not None else max(1, int(round(defaults.lag_s / dta)))
    if s["max_hypotheses"] is None:
        s["max_hypotheses"] = defaults.max_hypotheses
    if s["calibrate"] is None:
        s["calibrate"] = bool(not given and prof is None and not fixed_by_daemon and defaults.calibrate == "auto")
    resolved = ResolvedSettings(**s)
    if resolved.dims > limits.max_dims:
        raise SessionError(ErrorCode.LIMIT_EXCEEDED, f"dims={resolved.dims} exceeds this daemon's {limits.max_dims}")
    if resolved.lag > limits.max_lag:
        raise SessionError(ErrorCode.LIMIT_EXCEEDED, f"lag={resolved.lag} exceeds this daemon's {limits.max_lag}")
    if resolved.max_hypotheses == 0 or resolved.max_hypotheses > limits.max_hypotheses:
        raise SessionError(ErrorCode.LIMIT_EXCEEDED, f"max_hypotheses={resolved.max_hypotheses}: this daemon allows "
                                                     f"1..{limits.max_hypotheses} (exact filtering is not served)")
    need = engine_bytes(resolved)
    if need > limits.max_stream_bytes:
        raise SessionError(ErrorCode.LIMIT_EXCEEDED,
                           f"these settings need {need / 2**20:.0f} MiB of engine memory; this daemon allows "
                           f"{limits.max_stream_bytes / 2**20:.0f} MiB per stream (fewer max_hypotheses or dims)")
    if resolved.nu is not None and not resolved.nu > resolved.dims - 1:
        raise SessionError(ErrorCode.BAD_SETTINGS, f"nu={resolved.nu} must exceed dims-1={resolved.dims - 1}")
    return resolved


def engine_bytes(settings: StreamSettings) -> int:
    """Memory the engine allocates for a stream: per run-length hypothesis the Gauss-Wishart statistics
    (8 * (L(L+1)/2 + S(S+1)/2 + S*L + 2) bytes, S = order + 1) plus 16 bytes of weights, for max_hypotheses + 1
    slots (the statistics' rounded up: slot_capacity), and the D x (D+1) lag table. An open asking for more than
    limits.max_stream_bytes is refused, so that one message cannot make the daemon allocate gigabytes (dims 512
    with 4096 hypotheses would be 4 GB). Reads dims, order, max_hypotheses, lag and, for a self-calibrating
    stream, its analysis rate and granularity."""
    order = max(settings.order, CALIBRATION_ORDER) if settings.calibrate else settings.order
    L, S, R, D = settings.dims, order + 1, settings.max_hypotheses, settings.lag
    statistics = slot_capacity(R + 1) * 8 * (L * (L + 1) // 2 + S * (S + 1) // 2 + S * L + 2)
    total = statistics + (R + 1) * 16 + 8 * max(D, 1) * (D + 1)
    if settings.calibrate:   # the analysis frames a calibration window and a switch's replay keep
        dta = settings.dt * (settings.decimation or 1)
        total += 8 * L * selfcal.Schedule.for_stream(settings.granularity or "movements", dta).window
    return total


def same_settings(a: StreamSettings, b: StreamSettings) -> bool:
    """Whether a re-open asks for the stream's settings (a resume) rather than different ones."""
    return a == b


def model_key(settings: ResolvedSettings) -> tuple:
    """What the observation model depends on: streams with equal keys can share one model."""
    noise = settings.noise_sd
    noise_key = tuple(np.asarray(noise, dtype=float).tolist()) if isinstance(noise, np.ndarray) else float(noise)
    return (settings.dims, settings.order, float(settings.dt) * settings.decimation, float(settings.coef_var),
            None if settings.nu is None else float(settings.nu), noise_key, float(settings.velocity_prec))
