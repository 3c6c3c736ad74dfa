"""Bounded work and output per step of a stream (protocol/SPEC.md, "Work and output bounds").

A `frames` message may hold up to 4096 frames, and what one frame costs depends on the stream's settings (dims,
order, max_hypotheses, lag): at lag 1024 or dims 128 one message is seconds of engine time, and with all_lags
its `update` would be tens of MB. So a stream takes a message in *slices*: each slice completes at most
`slice_rows` analysis frames (the frames filled in for a counter gap count too), so that its engine work stays
within MAX_SLICE_WORK (or one analysis frame, which must stay within MAX_FRAME_WORK) and its `update` within
MAX_UPDATE_BYTES. Both numbers are protocol constants and the cut
depends only on the stream's settings and state, so `replay --local` cuts exactly where the daemon does and the
two publish the same messages. The daemon runs one slice of a stream per loop turn and lets the other tasks
(control, watchdog, heartbeats) and the other streams run between slices.

Work is counted in units of about a nanosecond of one core of the reference machine (an x86-64 laptop core):
per analysis frame, for each of the max_hypotheses + 1 run-length hypotheses, a fixed part plus its
Gauss-Wishart statistics' values plus the lag (the hypothesis' share of the lag table), and the lag table's
shift. A model that errs high is harmless (slices get smaller); tests/service/stream/test_workbounds_session.py
holds the engine's measured time per unit below a bound.
"""
from __future__ import annotations

from actseg.protocol.limits import MAX_FRAME_WORK, MAX_SLICE_WORK, MAX_UPDATE_BYTES
from actseg.service.stream.settings import CALIBRATION_ORDER

UPDATE_OVERHEAD = 512        # bytes of an update besides its rows (map keys, stream id, array headers)
SNDHWM_OVERHEAD = 256        # bytes libzmq keeps per queued message besides the payload (msg_t, topic, malloc)
# The largest message any stream publishes, as queued for a subscriber: an update (at most MAX_UPDATE_BYTES), or
# a stream_opened (at most 512 channel names of 64 characters and a noise_sd per channel: about 40 KiB)
MAX_PUBLICATION = MAX_UPDATE_BYTES + SNDHWM_OVERHEAD


def frame_work(dims: int, order: int, max_hypotheses: int, lag: int) -> int:
    """Work units of one analysis frame of the engine with these settings."""
    L, S, D = int(dims), int(order) + 1, int(lag)
    values = L * (L + 1) // 2 + S * L + S * (S + 1) // 2
    return (int(max_hypotheses) + 1) * (100 + values + (14 * D) // 10) + D * D // 20


def engine_order(settings) -> int:
    """The largest order the stream's engine may run with (a self-calibrating stream may switch to the
    calibration's largest order)."""
    return max(settings.order, CALIBRATION_ORDER) if settings.calibrate else settings.order


def settings_work(settings) -> int:
    """Work units of one analysis frame of a stream with these (resolved) settings."""
    return frame_work(settings.dims, engine_order(settings), settings.max_hypotheses, settings.lag)


def row_bytes(lag: int, all_lags: bool) -> int:
    """Bytes of one `update` row: q(D) or q(0..D), and its timestamp."""
    return 8 * ((int(lag) + 1) if all_lags else 1) + 8


def slice_rows(settings) -> int:
    """Analysis frames one slice may complete: within MAX_SLICE_WORK and MAX_UPDATE_BYTES, at least 1."""
    by_work = MAX_SLICE_WORK // settings_work(settings)
    by_bytes = (MAX_UPDATE_BYTES - UPDATE_OVERHEAD) // row_bytes(settings.lag, settings.all_lags)
    return max(1, min(by_work, by_bytes))


def settings_fit(settings) -> str | None:
    """Why one analysis frame of these settings costs more than MAX_FRAME_WORK (None: it does not). A slice
    holds at least one analysis frame, so such a stream could not bound the work of one step: `open` is refused
    (LIMIT_EXCEEDED)."""
    work = settings_work(settings)
    if work <= MAX_FRAME_WORK:
        return None
    return (f"one analysis frame of dims={settings.dims}, order {engine_order(settings)}, max_hypotheses="
            f"{settings.max_hypotheses}, lag {settings.lag} costs {work} work units, more than one step may "
            f"({MAX_FRAME_WORK}; protocol/SPEC.md, Work and output bounds): fewer max_hypotheses or dims")
