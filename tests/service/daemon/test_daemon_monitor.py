"""Why a connection ended (service/daemon/monitor.py), decided on a real kernel socket pair: the daemon's end is
closed as libzmq would close it, the monitor's duplicate descriptor stays, and the peer then sends, closes or
stays silent."""
import asyncio
import os
import socket

import zmq

from actseg.service.daemon import monitor
from actseg.service.daemon.metrics import Metrics
from actseg.service.daemon.monitor import SocketMonitors


def new_monitors():
    metrics = Metrics()
    return metrics, SocketMonitors(metrics, warn=lambda *a, **k: None)


def cut_connection(mon: SocketMonitors, pending: bytes = b"") -> socket.socket:
    """A connection the monitor saw accepted, then cut by 'libzmq' with `pending` unread; returns the peer's end."""
    peer, ours = socket.socketpair()
    fd = ours.fileno()
    mon._on_event("ingest", {"event": zmq.EVENT_ACCEPTED, "value": fd})
    if pending:
        peer.send(pending)
    ours.close()
    mon._on_event("ingest", {"event": zmq.EVENT_DISCONNECTED, "value": fd})
    return peer


def counted(metrics) -> dict:
    return {labels[1]: child.value for labels, child in metrics.disconnects.children.items() if child.value}


def disconnect_then(action, wait: float):
    """The peer does `action(peer)` 20 ms after the cut; returns (what was counted right after the DISCONNECTED
    event, what was counted `wait` seconds after the action)."""
    async def scenario():
        metrics, mon = new_monitors()
        peer = cut_connection(mon)
        at_once = counted(metrics)
        await asyncio.sleep(0.02)
        action(peer)
        await asyncio.sleep(wait)
        later = counted(metrics)
        mon.close()
        peer.close()
        assert not mon._watched and not mon._dups    # every duplicate descriptor released
        return at_once, later
    return asyncio.run(scenario())


def test_input_arriving_after_the_cut_is_an_oversize_message():
    at_once, later = disconnect_then(lambda peer: peer.send(b"the rest of a message"), wait=0.1)
    assert at_once == {}                             # not decided while the connection is open and silent
    assert later == {"too_large": 1}


def test_end_of_file_after_the_cut_is_a_peer_that_closed():
    at_once, later = disconnect_then(lambda peer: peer.shutdown(socket.SHUT_WR), wait=0.1)
    assert at_once == {} and later == {"peer_closed": 1}


def test_a_connection_silent_for_the_grace_period_was_dropped():
    at_once, later = disconnect_then(lambda peer: None, wait=monitor.GRACE_SECONDS + 0.1)
    assert at_once == {} and later == {"dropped": 1}


def test_input_already_pending_at_the_cut_is_decided_at_once():
    async def scenario():
        metrics, mon = new_monitors()
        peer = cut_connection(mon, pending=b"unread")
        got = counted(metrics), len(mon._watched)
        mon.close()
        peer.close()
        return got
    assert asyncio.run(scenario()) == ({"too_large": 1}, 0)


def test_without_an_event_loop_a_silent_connection_counts_as_dropped_at_once():
    metrics, mon = new_monitors()
    peer = cut_connection(mon)
    assert counted(metrics) == {"dropped": 1} and not mon._watched
    peer.close()
    fds_before = len(os.listdir("/proc/self/fd"))
    mon.close()
    assert len(os.listdir("/proc/self/fd")) <= fds_before


def test_closing_the_monitors_during_the_grace_period_counts_the_connection_once():
    async def scenario():
        metrics, mon = new_monitors()
        peer = cut_connection(mon)
        assert len(mon._watched) == 1
        mon.close()                                   # the daemon stops before the connection is decided
        await asyncio.sleep(monitor.GRACE_SECONDS + 0.05)   # the cancelled timer must not count it again
        peer.close()
        return counted(metrics), len(mon._watched)
    assert asyncio.run(scenario()) == ({"dropped": 1}, 0)
