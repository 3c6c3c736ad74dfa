"""`actseg replay --local`: the daemon's per-stream pipeline (StreamSession: engine, counters, sequence
numbers, boundary events) run in-process, batch for batch as `replay --to` sends them, so the published
messages are the ones a daemon with built-in defaults would publish."""
from __future__ import annotations

from actseg.protocol import Frames, StreamSettings
from actseg.client.replay_input import ReplayInput, batches
from actseg.protocol.settings import check_names
from actseg.service.stream.defaults import ModelDefaults, StreamLimits
from actseg.service.stream.event_policy import DEFAULT_POLICY, DEFAULT_THRESHOLD
from actseg.service.stream.session import StreamSession
from actseg.service.stream.settings import resolve_settings


def local_session(inp: ReplayInput, stream: str, settings: dict, all_lags: bool = False,
                  defaults: ModelDefaults | None = None, limits: StreamLimits | None = None,
                  threshold: float = DEFAULT_THRESHOLD, policy: str = DEFAULT_POLICY) -> StreamSession:
    """The session of a replay: `settings` are keyword settings as `open` names them (the model options')."""
    check_names(settings)
    requested = StreamSettings(inp.dims, inp.dt, tuple(inp.channels), all_lags=all_lags,
                               first_counter=inp.first_counter, **settings)
    limits = limits or StreamLimits()
    resolved = resolve_settings(requested, defaults or ModelDefaults(), limits)
    return StreamSession(stream, resolved, limits, threshold, policy=policy)


def replay_local(inp: ReplayInput, stream: str, settings: dict, batch: int = 1, all_lags: bool = False,
                 defaults: ModelDefaults | None = None, threshold: float = DEFAULT_THRESHOLD):
    """Yield every message the daemon would publish for this replay (stream_opened ... stream_closed)."""
    session = local_session(inp, stream, settings, all_lags, defaults, threshold=threshold)
    yield from session.open_messages()
    for counter, ts, X, _start, _end in batches(inp, batch):
        out = session.process(Frames(stream, counter, ts, X))
        yield from out.published
    yield from session.close("close")
