"""ZeroMQ socket monitors: why connections to the daemon end, counted and logged.

libzmq decides some refusals below the application: a message beyond ZMQ_MAXMSGSIZE makes it drop the
connection before the message is buffered (nobody is left to answer), a Curve client whose key is not allowed
fails the handshake. The socket monitor reports these as events; this module turns them into
`actseg_disconnects_total{socket, cause}` and a log line each.

    cause             what happened
    too_large         libzmq cut the connection while input was still arriving: a message beyond
                      ZMQ_MAXMSGSIZE (or another ZMTP framing violation after the handshake; libzmq does not say
                      which, and a rig using our client cannot produce the latter)
    peer_closed       the peer closed its end (a rig that exited or closed its socket)
    dropped           libzmq closed a connection whose peer was still there with nothing pending
    auth_failed       Curve (ZAP) refused the client's key
    handshake_failed  the peer does not speak ZMTP or the security mechanism does not match (e.g. plain vs Curve)

Every connection is counted once, at its DISCONNECTED event; a handshake failure (reported just before it)
gives that disconnect its cause. Otherwise the event carries no reason, so the reason is read off the
connection itself: when a connection is accepted, the monitor keeps a duplicate of its file descriptor; at the
disconnect it peeks at that descriptor (MSG_PEEK, non-blocking): unread input means libzmq gave up
mid-message, end-of-file means the peer closed. A connection that is open with nothing pending yet is watched
for up to GRACE_SECONDS more before it counts as 'dropped': libzmq reads a large message in 8 KiB batches and can
refuse it on the first one, before the sender's next batch has arrived (a sender that is slow, or descheduled,
under load), and the rest of the oversize message then arrives within milliseconds. The duplicate is closed as
soon as the cause is known (until then it keeps the kernel socket open).

File descriptors. Duplicates are kept for at most MAX_TRACKED connections, a small fraction of the process's
descriptor limit (the others are classified without one: 'peer_closed'), so that connections that never finish
their handshake (held by libzmq for at most ZMQ_HANDSHAKE_IVL, `[limits] handshake_timeout`) cost one
descriptor each, not two. The connections held at once over all sockets are capped (`max_connections`): a
connection accepted beyond the cap is shut down at once (counted in actseg_connections_shed_total), so that a
flood of half-open connections cannot take the descriptors the daemon needs for its streams, files and sockets
(libzmq's accept loop spins on EMFILE).
"""
from __future__ import annotations

import asyncio
import logging
import os
import resource
import socket

import zmq
import zmq.asyncio
from zmq.utils.monitor import parse_monitor_message

log = logging.getLogger("actseg.daemon.monitor")

_EVENT_NAMES = {zmq.EVENT_ACCEPTED: "accepted", zmq.EVENT_DISCONNECTED: "disconnected",
                zmq.EVENT_ACCEPT_FAILED: "accept_failed",
                zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL: "handshake_failed_protocol",
                zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL: "handshake_failed",
                zmq.EVENT_HANDSHAKE_FAILED_AUTH: "handshake_failed_auth"}
_EVENTS = 0
for _event in _EVENT_NAMES:
    _EVENTS |= _event


def descriptor_limit() -> int:
    return resource.getrlimit(resource.RLIMIT_NOFILE)[0]


def descriptors_open() -> int:
    try:
        return len(os.listdir("/proc/self/fd"))
    except OSError:
        return 64


MAX_TRACKED = max(16, min(4096, descriptor_limit() // 16))   # duplicated descriptors kept at most
GRACE_SECONDS = 0.25    # how long an open, silent connection is watched before it counts as 'dropped'


def classify_pending(fd: int) -> str:
    """'too_large' (unread input), 'peer_closed' (EOF) or 'dropped' (open, nothing pending) for a duplicate."""
    try:
        sock = socket.socket(fileno=os.dup(fd))
    except OSError:
        return "dropped"
    try:
        sock.setblocking(False)
        data = sock.recv(1, socket.MSG_PEEK)
        return "too_large" if data else "peer_closed"
    except (BlockingIOError, InterruptedError):
        return "dropped"
    except OSError:          # reset by the peer, or not a socket any more
        return "peer_closed"
    finally:
        sock.close()


class SocketMonitors:
    """One monitor PAIR per daemon socket, drained by one asyncio task (`run`)."""

    def __init__(self, metrics, warn=None, max_connections: int = 0):
        """`warn(key, msg, **extra)`: a rate-limited warning (the daemon's), so a peer that reconnects and
        misbehaves in a loop costs one log line per window, not one per connection."""
        self.metrics = metrics
        self._warn = warn or (lambda _key, msg, **extra: log.warning(msg, extra=extra))
        self._monitors: list[tuple[str, zmq.Socket, zmq.Socket]] = []   # (name, socket, monitor PAIR)
        self._dups: dict[tuple[str, int], int] = {}                      # (socket name, libzmq fd) -> our dup
        self._failed: dict[str, str] = {}                                # socket name -> handshake failure seen
        self._watched: dict[int, tuple] = {}                             # dup -> (loop, timer, socket, event)
        self._live: set = set()                                          # (socket name, libzmq fd) connected
        self.max_connections = max_connections or self.default_max_connections()
        self.max_tracked = MAX_TRACKED

    @staticmethod
    def default_max_connections() -> int:
        """Half of the descriptors the process has left now (call at start-up, after the warm-up)."""
        return max(8, (descriptor_limit() - descriptors_open()) // 2)

    def watch(self, name: str, sock: zmq.Socket) -> None:
        """Monitor `sock` (call after bind, before peers can connect in earnest)."""
        mon = sock.get_monitor_socket(_EVENTS)   # a zmq.asyncio socket when `sock` is one
        self._monitors.append((name, sock, mon))

    def _on_event(self, name: str, event: dict) -> None:
        kind, value = event["event"], event["value"]
        event_name = _EVENT_NAMES.get(kind, str(int(kind)))
        if name == "ingest":
            self.metrics.ingest_connections.labels(event_name).inc()
        if kind == zmq.EVENT_ACCEPT_FAILED:      # EMFILE/ENFILE in libzmq's accept (value: errno)
            self._warn(("monitor", name, "accept_failed"), "a connection could not be accepted", socket=name,
                       errno=int(value), error=os.strerror(int(value)))
            return
        if kind == zmq.EVENT_ACCEPTED:
            self._live.add((name, value))
            if len(self._live) > self.max_connections:
                self._shed(name, value)
                return
            if len(self._dups) < self.max_tracked:
                try:
                    self._dups[(name, value)] = os.dup(value)
                except OSError:
                    pass
            return
        if kind in (zmq.EVENT_HANDSHAKE_FAILED_AUTH, zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL,
                    zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL):
            # the connection's DISCONNECTED follows (its value is the fd, this one's an error code): it carries
            # the cause, so that every connection is counted once (auth_failed wins over a generic failure)
            if self._failed.get(name) != "auth_failed":
                self._failed[name] = "auth_failed" if kind == zmq.EVENT_HANDSHAKE_FAILED_AUTH else "handshake_failed"
            return
        if kind != zmq.EVENT_DISCONNECTED:
            return
        self._live.discard((name, value))
        dup = self._dups.pop((name, value), None)
        failed = self._failed.pop(name, None)
        if failed is not None:
            cause = failed
        elif dup is None:
            cause = "peer_closed"
        else:
            cause = classify_pending(dup)
            if cause == "dropped" and self._watch_silent(dup, name, event_name):
                return                   # counted when input, end-of-file or the grace period comes
        if dup is not None:
            os.close(dup)
        self._count(name, cause, event_name)

    def _shed(self, name: str, fd: int) -> None:
        """Close a connection beyond max_connections: shut its socket down (libzmq then closes it)."""
        try:
            sock = socket.socket(fileno=fd)
        except OSError:
            return
        try:
            sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        finally:
            sock.detach()                 # the descriptor stays libzmq's
        self.metrics.connections_shed.labels(name).inc()
        self._warn(("monitor", name, "shed"), "a connection beyond max_connections was closed", socket=name,
                   max_connections=self.max_connections)

    def _watch_silent(self, dup: int, name: str, event_name: str) -> bool:
        """Decide the cause of an open, silent connection later (module docstring); False without a running
        event loop (then it is 'dropped' now)."""
        if len(self._watched) >= self.max_tracked:        # a flood of silent disconnects: hold no more descriptors
            return False
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return False
        timer = loop.call_later(GRACE_SECONDS, self._settle, dup)
        self._watched[dup] = (loop, timer, name, event_name)
        loop.add_reader(dup, self._settle, dup)       # readable: input or end-of-file
        return True

    def _settle(self, dup: int) -> None:
        """Count a watched connection with the cause it shows now (input, end-of-file, or still silent)."""
        entry = self._watched.pop(dup, None)
        if entry is None:
            return
        loop, timer, name, event_name = entry
        timer.cancel()
        loop.remove_reader(dup)                       # (a no-op once the loop is closed)
        cause = classify_pending(dup)
        os.close(dup)
        self._count(name, cause, event_name)

    def _count(self, name: str, cause: str, event_name: str) -> None:
        self.metrics.disconnects.labels(name, cause).inc()
        if cause == "peer_closed":
            log.debug("a peer disconnected", extra={"socket": name, "cause": cause})
        else:
            detail = {"too_large": "a message beyond ZMQ_MAXMSGSIZE (or a framing violation) cut the connection",
                      "auth_failed": "Curve authentication refused a client key",
                      "handshake_failed": "a peer failed the ZMTP/security handshake",
                      "dropped": "a connection was dropped"}[cause]
            self._warn(("monitor", name, cause), detail, socket=name, cause=cause, event=event_name)

    def drain(self) -> int:
        """Handle every queued monitor event; returns how many."""
        handled = 0
        for name, _sock, mon in self._monitors:
            raw = zmq.Socket.shadow(mon.underlying)      # synchronous NOBLOCK receives, no future per event
            while True:
                try:
                    frames = raw.recv_multipart(zmq.NOBLOCK)
                except zmq.Again:
                    break
                handled += 1
                try:
                    self._on_event(name, parse_monitor_message(frames))
                except Exception:      # monitoring must never take the daemon down
                    log.exception("socket monitor event not handled", extra={"socket": name})
        return handled

    async def run(self) -> None:
        if not self._monitors:
            return
        poller = zmq.asyncio.Poller()
        for _name, _sock, mon in self._monitors:
            poller.register(mon, zmq.POLLIN)
        while True:
            await poller.poll()
            self.drain()
            await asyncio.sleep(0)

    def close(self) -> None:
        """Stop monitoring (before the sockets close) and release the duplicated descriptors."""
        self.drain()
        for _name, sock, mon in self._monitors:
            try:
                sock.disable_monitor()
            except zmq.ZMQError:
                pass
            mon.close(linger=0)
        self._monitors.clear()
        for dup in list(self._watched):               # undecided: counted as they stand
            self._settle(dup)
        for dup in self._dups.values():
            try:
                os.close(dup)
            except OSError:
                pass
        self._dups.clear()

