"""Automatic priors and granularity: profiles of segmentation settings, chosen from the data.

    from actseg.service.calibration import calibrate, Profile, load_profile
    res = calibrate(X, dt, granularity="movements")     # type-II ML on the exact renewal-prior evidence
    res.profile.save("me.toml")                         # order, noise_sd per channel, coef_var, hazard, ...
    prof = Profile.load("me.toml")
    seg = prof.segmenter(dims=X.shape[1], dt=dt)        # an OnlineSegmenter with the profile's settings
    settings = load_profile("me.toml")                  # dict with the protocol's names (a report)
    settings = stream_settings("me", dims=8, dt=1/30)   # the same, checked against a live stream's dims and rate
    s = prof.stream_settings(dims=8, dt=1/30)           # a StreamSettings: what a stream opened with it gets

Modules: ``evidence`` (the objective), ``search`` (grid + local refinement), ``granularity`` (movements vs
activities, presets), ``fit`` (``calibrate``), ``profile`` (TOML files, ``load_profile``), ``toml_writer``.
"""
from .evidence import RenewalEvidence, coefficient_precision, make_model
from .fit import DEFAULT_ANALYSIS_FPS, calibrate, summary_rows
from .granularity import activities_profile, preset
from .lookup import find_profile, load_profile, stream_settings
from .profile import GRANULARITIES, Profile, ProfileError
from .search import CalibrationResult, OrderFit, calibrate_movements, decimate

__all__ = ["calibrate", "calibrate_movements", "CalibrationResult", "OrderFit", "Profile", "ProfileError",
           "load_profile", "find_profile", "stream_settings", "preset", "activities_profile", "GRANULARITIES", "RenewalEvidence",
           "make_model", "coefficient_precision", "decimate", "summary_rows", "DEFAULT_ANALYSIS_FPS"]
