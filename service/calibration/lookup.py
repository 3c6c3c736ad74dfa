"""Finding a profile by path, by name on the profile search path, or as a built-in granularity preset, and
resolving what a live stream's `open` names (profile and/or granularity) to settings."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from .granularity import preset
from .profile import GRANULARITIES, PROFILE_DIR_ENV, Profile, ProfileError


def profile_search_path() -> list[Path]:
    """Where a profile *name* is looked up: $ACTSEG_PROFILE_DIR (':'-separated), ~/.config/actseg/profiles."""
    dirs = [Path(p) for p in os.environ.get(PROFILE_DIR_ENV, "").split(os.pathsep) if p]
    return dirs + [Path.home() / ".config" / "actseg" / "profiles"]


def find_profile(path_or_name) -> Profile:
    """A Profile from a file path, a name on the search path (NAME.toml), or a built-in granularity preset
    ("movements", "activities"; see actseg.service.calibration.granularity)."""
    text = str(path_or_name)
    p = Path(text).expanduser()
    if p.suffix == ".toml" or os.sep in text or p.is_file():
        if not p.is_file():
            raise ProfileError(f"{p}: no such profile file")
        return Profile.load(p)
    for d in profile_search_path():
        cand = d / f"{text}.toml"
        if cand.is_file():
            return Profile.load(cand)
    if text in GRANULARITIES:
        return preset(text)
    raise ProfileError(f"profile {text!r} not found (looked for {text}.toml in "
                       f"{', '.join(str(d) for d in profile_search_path())}; built-in: {', '.join(GRANULARITIES)})")


def load_profile(path_or_name) -> dict[str, Any]:
    """The daemon's entry point: a profile file or name -> a dict of model/segmenter settings with the protocol's
    names (``Profile.settings()``; ``hazard`` per frame at the profile's own rate, or None for a rate-free
    preset: compute it for the stream with ``dt / settings["mean_segment_s"]``)."""
    return find_profile(path_or_name).settings()


def stream_settings(profile: str | None, dims: int, dt: float, granularity: str | None = None) -> dict[str, Any]:
    """What a live stream's `open` (profile and/or granularity named) resolves to: ``Profile.settings(dims, dt)``
    with the hazard at the stream's dt. ``profile`` None and a granularity: the built-in preset of that level.
    Raises ProfileError if the profile is not found, is for another granularity, has noise scales for another
    number of channels, or belongs to another frame rate (a live stream cannot be decimated)."""
    if profile is None and granularity is None:
        raise ProfileError("name a profile or a granularity")
    if profile is None:
        if granularity not in GRANULARITIES:
            raise ProfileError(f"granularity must be one of {', '.join(GRANULARITIES)}, not {granularity!r}")
        prof = preset(granularity)
    else:
        prof = find_profile(profile)
        if granularity is not None and prof.granularity != granularity:
            raise ProfileError(f"profile {prof.name!r} is for {prof.granularity}, not {granularity}")
    k, message = prof.check_rate(dt)
    if k != 1:
        raise ProfileError(f"profile {prof.name!r}: {message}; calibrate one at this rate "
                           f"(actseg calibrate --analysis-fps {1 / dt:g})")
    return prof.settings(dims, dt)
