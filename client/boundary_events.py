"""From boundary publications to the boundaries that stand.

The daemon publishes an event when it opens, again at each revision (same id, higher revision; its frame may
move) and finally at lag D (final=True; confirmed=False retracts it). A consumer that wants "the boundaries"
keeps the latest publication of each id and drops the unconfirmed ones. Event ids are unique within one
incarnation of a stream (a stream closed and opened again numbers its events afresh): publications are told
apart by stream, incarnation and id.
"""
from __future__ import annotations


def _get(event, name, default=None):
    return event.get(name, default) if isinstance(event, dict) else getattr(event, name, default)


def standing(publications) -> list:
    """The latest publication of every event (stream, incarnation, id) that is confirmed, in frame order (objects
    or dicts)."""
    latest: dict = {}
    for ev in publications:
        key = (_get(ev, "stream"), _get(ev, "incarnation"), _get(ev, "id"))
        old = latest.get(key)
        if old is None or _get(ev, "revision", 0) >= _get(old, "revision", 0):
            latest[key] = ev
    return sorted((ev for ev in latest.values() if _get(ev, "confirmed", True)), key=lambda ev: _get(ev, "frame"))
