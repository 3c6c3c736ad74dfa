"""Profiles: a segmentation set-up in a TOML file (written by `actseg calibrate`, read by `segment`, `replay`,
the daemon and the Python API).

    [profile]        name, granularity ("movements" | "activities"), version
    [model]          order, noise_sd (one value per channel), coef_var, nu (absent: L + 2), velocity_prec
                     (1 = the paper's prior; > 1 the zero-velocity prior), fps (the rate the scales belong to)
    [segmentation]   mean_segment_s (the constant hazard is dt / mean_segment_s per frame), max_segment_s
                     (the band the calibration's evidence used, checked not to decide it; `segment --profile`
                     chooses its own band from the recording, see actseg.service.offline.band), method
                     ("renewal": the prior the scales were calibrated under)
    [online]         lag, max_hypotheses (absent: the stream's / daemon's defaults)
    channels         the channel names the noise scales belong to, in order
    [provenance]     input file, date, analysis rate, decimation, log evidence, evaluations, seconds
    [evidence]       the evidence surface the calibration saw (see actseg.service.calibration.calibrate)

Why fps is part of a profile. The evidence-optimal noise scale is a per-frame quantity and real joint-angle
residuals are not white: calibrating the same recording at 30, 60 and 120 Hz gives noise scales of about
0.003, 0.002 and 0.001 rad (CMU 14_14 arms, order 3), so a profile is valid at its own rate. Offline
commands decimate an input at an integer multiple of it (every k-th frame); for other rates
`check_rate` says how far off it is.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from actseg.protocol.settings import StreamSettings

from actseg.service.online import DEFAULT_MAX_HYPOTHESES, OnlineSegmenter

from . import toml_writer
from .evidence import make_model

PROFILE_VERSION = 1
GRANULARITIES = ("movements", "activities")
PROFILE_DIR_ENV = "ACTSEG_PROFILE_DIR"


class ProfileError(ValueError):
    """A profile file is missing, malformed or does not fit the data."""


@dataclass
class Profile:
    granularity: str = "movements"
    order: int = 3
    noise_sd: list[float] | float = 0.05
    coef_var: float = 160.0
    nu: float | None = None
    velocity_prec: float = 1.0
    fps: float | None = None               # None: not tied to a rate (built-in presets)
    mean_segment_s: float = 1.0
    max_segment_s: float = 2.0
    method: str = "renewal"
    lag: int | None = None
    max_hypotheses: int | None = None
    channels: list[str] = field(default_factory=list)
    name: str | None = None
    provenance: dict = field(default_factory=dict)
    evidence: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.granularity not in GRANULARITIES:
            raise ProfileError(f"granularity must be one of {', '.join(GRANULARITIES)}, not {self.granularity!r}")
        if isinstance(self.noise_sd, np.ndarray):
            self.noise_sd = [float(v) for v in self.noise_sd]
        sd = np.atleast_1d(np.asarray(self.noise_sd, dtype=float))
        if sd.size == 0 or not np.all(np.isfinite(sd) & (sd > 0)):
            raise ProfileError("noise_sd must be positive and finite")
        for name in ("coef_var", "velocity_prec", "mean_segment_s", "max_segment_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ProfileError(f"{name} must be a positive number, got {v!r}")
        if not (0 <= int(self.order) <= 8):
            raise ProfileError(f"order must be in 0..8, got {self.order}")
        if self.fps is not None and not (math.isfinite(self.fps) and self.fps > 0):
            raise ProfileError(f"fps must be positive, got {self.fps}")
        if self.channels and isinstance(self.noise_sd, list) and len(self.noise_sd) != len(self.channels):
            raise ProfileError(f"{len(self.noise_sd)} noise_sd values for {len(self.channels)} channels")
        self.order = int(self.order)

    # ---- use ---------------------------------------------------------------------------------------------
    @property
    def dt(self) -> float | None:
        return None if self.fps is None else 1.0 / self.fps

    def noise_sd_for(self, dims: int) -> np.ndarray:
        sd = np.atleast_1d(np.asarray(self.noise_sd, dtype=float))
        if sd.size == 1:
            return np.full(dims, float(sd[0]))
        if sd.size != dims:
            raise ProfileError(f"the profile has noise scales for {sd.size} channels, the data has {dims}")
        return sd

    def hazard(self, dt: float) -> float:
        """The constant hazard per frame at frame interval dt: a mean segment of mean_segment_s seconds."""
        return float(min(0.5, dt / self.mean_segment_s))

    def max_segment_len(self, dt: float) -> int:
        return max(1, int(round(self.max_segment_s / dt)))

    def model(self, dims: int, dt: float | None = None):
        """The GaussWishartPoly this profile describes, at frame interval dt (default: the profile's own)."""
        dt = self._dt(dt)
        return make_model(dims, dt, self.order, self.noise_sd_for(dims), self.coef_var, self.nu, self.velocity_prec)

    def segmenter(self, dims: int, dt: float | None = None, *, lag: int | None = None,
                  max_hypotheses: int | None | str = "profile", **kwargs):
        """An OnlineSegmenter with this profile's model and hazard; lag / max_hypotheses fall back to the
        profile's, then to the engine's defaults (30, DEFAULT_MAX_HYPOTHESES)."""
        dt = self._dt(dt)
        lag = lag if lag is not None else (self.lag if self.lag is not None else 30)
        if max_hypotheses == "profile":
            max_hypotheses = self.max_hypotheses if self.max_hypotheses is not None else DEFAULT_MAX_HYPOTHESES
        return OnlineSegmenter(self.model(dims, dt), hazard=self.hazard(dt), lag=lag,
                               max_hypotheses=max_hypotheses, **kwargs)

    def stream_settings(self, dims: int, dt: float) -> StreamSettings:
        """What this profile gives a stream of `dims` channels analysed at interval dt (decimation 1): the model
        settings (``noise_sd`` a float when all channels share it, else a float64 array), the hazard at dt, the
        profile's lag and max_hypotheses (None: the daemon's), its granularity, name and velocity_prec."""
        sd = self.noise_sd_for(dims)
        return StreamSettings(
            dims=dims, dt=float(dt), channels=tuple(self.channels), order=self.order,
            noise_sd=float(sd[0]) if np.all(sd == sd[0]) else sd.copy(), coef_var=float(self.coef_var),
            nu=None if self.nu is None else float(self.nu), hazard=self.hazard(dt), lag=self.lag,
            max_hypotheses=self.max_hypotheses, profile=self.name, granularity=self.granularity, decimation=1,
            velocity_prec=float(self.velocity_prec))

    def settings(self, dims: int | None = None, dt: float | None = None) -> dict[str, Any]:
        """The profile as a plain report (`segment --json`, ``load_profile``): the stream settings' names (order,
        noise_sd, coef_var, nu, hazard, lag, max_hypotheses, velocity_prec, dt, granularity, channels, profile;
        what a stream gets is ``stream_settings``) plus fps, mean_segment_s, max_segment_s, max_segment_len,
        method. ``hazard`` is per frame at dt (default: the profile's rate; None if neither is known).
        ``noise_sd`` is a float when all channels share it, else a float64 array."""
        dt = dt if dt is not None else self.dt
        sd = np.atleast_1d(np.asarray(self.noise_sd, dtype=float)) if dims is None else self.noise_sd_for(dims)
        noise = float(sd[0]) if np.all(sd == sd[0]) else sd.copy()
        return {
            "order": self.order, "noise_sd": noise, "coef_var": float(self.coef_var),
            "nu": None if self.nu is None else float(self.nu),
            "hazard": None if dt is None else self.hazard(dt),
            "lag": self.lag, "max_hypotheses": self.max_hypotheses,
            "velocity_prec": float(self.velocity_prec), "dt": dt, "fps": self.fps,
            "granularity": self.granularity, "channels": list(self.channels),
            "mean_segment_s": float(self.mean_segment_s), "max_segment_s": float(self.max_segment_s),
            "max_segment_len": None if dt is None else self.max_segment_len(dt),
            "method": self.method, "profile": self.name,
        }

    def check_rate(self, dt: float, tolerance: float = 0.01) -> tuple[int, str | None]:
        """How to apply this profile to data at frame interval dt: ``(k, message)``. k >= 1 is the integer
        decimation that brings dt to the profile's rate (1 = same rate); k = 0 means no integer factor fits and
        ``message`` says so. A profile without fps fits any rate."""
        if self.fps is None:
            return 1, None
        k = 1.0 / (self.fps * dt)            # data rate / profile rate
        kr = int(round(k))
        if kr >= 1 and abs(k - kr) <= tolerance * k:
            return kr, None if kr == 1 else (f"decimating {1 / dt:g} Hz by {kr} to the profile's {self.fps:g} Hz")
        return 0, (f"the profile was calibrated at {self.fps:g} Hz, the data is at {1 / dt:g} Hz (not an integer "
                   "multiple); its noise scales are per-frame quantities and may not fit")

    def _dt(self, dt):
        if dt is None:
            if self.dt is None:
                raise ProfileError("this profile has no frame rate: give dt")
            return self.dt
        return float(dt)

    # ---- files -------------------------------------------------------------------------------------------
    def to_toml_dict(self) -> dict:
        sd = self.noise_sd if isinstance(self.noise_sd, list) else [float(self.noise_sd)]
        return {
            "channels": list(self.channels),
            "profile": {"version": PROFILE_VERSION, "name": self.name, "granularity": self.granularity},
            "model": {"model": "gauss_wishart_poly", "order": self.order, "noise_sd": [float(v) for v in sd],
                      "coef_var": float(self.coef_var), "nu": self.nu, "velocity_prec": float(self.velocity_prec),
                      "fps": self.fps},
            "segmentation": {"mean_segment_s": float(self.mean_segment_s), "max_segment_s": float(self.max_segment_s),
                             "method": self.method},
            "online": {"lag": self.lag, "max_hypotheses": self.max_hypotheses},
            "provenance": _clean(self.provenance),
            "evidence": _clean(self.evidence),
        }

    def dumps(self) -> str:
        return toml_writer.dumps(self.to_toml_dict(), header="actseg segmentation profile (actseg calibrate); "
                                 "see actseg.service.calibration.profile")

    def save(self, path) -> Path:
        path = Path(path)
        path.write_text(self.dumps())
        return path

    @classmethod
    def from_toml_dict(cls, d: dict, source: str = "profile") -> "Profile":
        try:
            head = d.get("profile", {})
            version = head.get("version", PROFILE_VERSION)
            if version > PROFILE_VERSION:
                raise ProfileError(f"{source}: profile version {version} is newer than this actseg ({PROFILE_VERSION})")
            m = d.get("model", {})
            if m.get("model", "gauss_wishart_poly") != "gauss_wishart_poly":
                raise ProfileError(f"{source}: model {m.get('model')!r} is not supported by profiles")
            seg, onl = d.get("segmentation", {}), d.get("online", {})
            sd = m.get("noise_sd", 0.05)
            if isinstance(sd, list):
                sd = [float(v) for v in sd]
                if len(sd) == 1:
                    sd = sd[0]
            known = {"channels", "profile", "model", "segmentation", "online", "provenance", "evidence"}
            unknown = set(d) - known
            if unknown:
                raise ProfileError(f"{source}: unknown table(s) or key(s) {', '.join(sorted(unknown))}")
            return cls(granularity=head.get("granularity", "movements"), name=head.get("name"),
                       order=int(m.get("order", 3)), noise_sd=sd, coef_var=float(m.get("coef_var", 160.0)),
                       nu=None if m.get("nu") is None else float(m["nu"]),
                       velocity_prec=float(m.get("velocity_prec", 1.0)),
                       fps=None if m.get("fps") is None else float(m["fps"]),
                       mean_segment_s=float(seg.get("mean_segment_s", 1.0)),
                       max_segment_s=float(seg.get("max_segment_s", 2.0)), method=seg.get("method", "renewal"),
                       lag=None if onl.get("lag") is None else int(onl["lag"]),
                       max_hypotheses=None if onl.get("max_hypotheses") is None else int(onl["max_hypotheses"]),
                       channels=[str(c) for c in d.get("channels", [])],
                       provenance=d.get("provenance", {}), evidence=d.get("evidence", {}))
        except ProfileError:
            raise
        except (TypeError, ValueError, AttributeError) as exc:
            raise ProfileError(f"{source}: {exc}") from None

    @classmethod
    def loads(cls, text: str, source: str = "profile") -> "Profile":
        try:
            return cls.from_toml_dict(tomllib.loads(text), source)
        except tomllib.TOMLDecodeError as exc:
            raise ProfileError(f"{source}: not valid TOML ({exc})") from None

    @classmethod
    def load(cls, path) -> "Profile":
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ProfileError(f"{path}: cannot read ({exc.strerror or exc})") from None
        prof = cls.loads(text, str(path))
        if prof.name is None:
            prof.name = path.stem
        return prof


def _clean(d):
    """Provenance/evidence as TOML-able plain values (numpy -> lists and floats)."""
    if isinstance(d, dict):
        return {str(k): _clean(v) for k, v in d.items() if v is not None}
    if isinstance(d, np.ndarray):
        return _clean(d.tolist())
    if isinstance(d, (list, tuple)):
        return [_clean(v) for v in d]
    if isinstance(d, np.generic):
        return d.item()
    return d


def profile_dict(profile: Profile) -> dict:
    """JSON-able form (for --json reports)."""
    return _clean(asdict(profile))
