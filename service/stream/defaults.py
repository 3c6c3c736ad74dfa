"""The defaults and limits a stream is resolved and admitted under.

The daemon fills them from its configuration ([model] and [limits], service/daemon/config.py); `actseg replay
--local` uses them as they are here, which is what a daemon with built-in defaults does."""
from __future__ import annotations

from dataclasses import dataclass

from actseg.protocol import limits as wire
from actseg.service.online.segmenter import DEFAULT_MAX_HYPOTHESES


@dataclass(frozen=True)
class ModelDefaults:
    """Settings a rig's `open` leaves nil (the same names and meanings as `actseg segment`'s options).

    With the model settings (order .. hazard) all unset, a stream that names none of them starts on its
    granularity's preset at its analysis rate and calibrates itself (service/stream/self_calibration.py); set any
    of them here and such streams use fixed settings instead: the given ones, the paper's priors for the rest
    (order 3, noise_sd 0.05 rad, coef_var 160, a mean segment of 1 s)."""
    order: int | None = None
    noise_sd: float | None = None    # radians (data units)
    coef_var: float | None = None
    nu: float | None = None          # None: the model's own default (dims + 2)
    hazard: float | None = None      # per analysis frame; None: dt_analysis / 1 s
    lag: int | None = None           # analysis frames; None: lag_s of them
    max_hypotheses: int = DEFAULT_MAX_HYPOTHESES   # 192 (why: segmenter.py); 0: exact (no pruning)
    analysis_fps: float = 30.0       # streams are analysed at about this rate (block means); 0: as they arrive
    lag_s: float = 1.5               # seconds of analysis time the published q looks back (the event policy's lag)
    granularity: str = "movements"   # what a stream that names no granularity is segmented into
    calibrate: str = "auto"          # "auto": streams without model settings calibrate themselves; "never"


@dataclass(frozen=True)
class StreamLimits:
    """What one stream may ask for (refused at `open` beyond them) and how far its counters may jump."""
    max_dims: int = wire.MAX_DIMS
    max_lag: int = wire.MAX_LAG
    max_hypotheses: int = 4096
    max_stream_bytes: int = 128 * 2**20  # engine memory one stream may ask for (dims, order, max_hypotheses, lag)
    max_gap_frames: int = 1200       # a counter jump up to this many frames is filled with missing frames
