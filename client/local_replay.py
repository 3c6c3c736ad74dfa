"""`actseg replay --local`: the daemon's per-stream pipeline (StreamSession: engine, counters, sequence
numbers, boundary events) run in-process, batch for batch as `replay --to` sends them, so the published
messages are the ones a daemon with built-in defaults would publish."""
from __future__ import annotations

from actseg.protocol import Frames, Open
from actseg.client.cli.replay_input import ReplayInput, batches
from actseg.service.daemon.config import Events, Limits, ModelDefaults
from actseg.service.stream.session import StreamSession, resolve_settings


def local_session(inp: ReplayInput, stream: str, settings: dict, all_lags: bool = False,
                  defaults: ModelDefaults | None = None, limits: Limits | None = None,
                  threshold: float = Events.threshold, policy: str = Events.policy) -> StreamSession:
    msg = Open(stream, inp.dims, inp.dt, list(inp.channels), all_lags=all_lags, first_counter=inp.first_counter,
               **settings)
    limits = limits or Limits()
    resolved = resolve_settings(msg, defaults or ModelDefaults(), limits)
    return StreamSession(stream, resolved, limits, threshold, policy=policy)


def replay_local(inp: ReplayInput, stream: str, settings: dict, batch: int = 1, all_lags: bool = False,
                 defaults: ModelDefaults | None = None, threshold: float = Events.threshold):
    """Yield every message the daemon would publish for this replay (stream_opened ... stream_closed)."""
    session = local_session(inp, stream, settings, all_lags, defaults, threshold=threshold)
    yield from session.open_messages()
    for counter, ts, X, _start, _end in batches(inp, batch):
        out = session.process(Frames(stream, counter, ts, X))
        yield from out.published
    yield from session.close("close")
