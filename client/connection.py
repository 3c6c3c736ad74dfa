"""Why a client socket has no answer: its ZeroMQ socket-monitor events, read back when a wait times out.

A refused Curve client hears nothing from the daemon over its messages, but the ZMTP handshake does tell it:
the daemon's authenticator answers an unknown key with ZAP status 400, and libzmq reports that to the client as
HANDSHAKE_FAILED_AUTH (value 400). The other outcomes can be told apart too: nothing accepts the connection
(only CONNECT_RETRIED), the security mechanisms differ (a plain client and a Curve daemon, or the reverse:
HANDSHAKE_FAILED_PROTOCOL), the Curve handshake fails without a status (the client holds the wrong server
public key: HANDSHAKE_FAILED_NO_DETAIL), or the handshake succeeds and still nothing comes (the wrong endpoint).

    watch = ConnectionWatch(sock)        # before sock.connect(): no event goes unseen
    sock.connect(endpoint)
    ...
    text = watch.explain(endpoint, waited_s, curve=uses_curve(sock))   # on a timeout
    watch.close()                        # before the socket closes
"""
from __future__ import annotations

import errno

import zmq
from zmq.utils.monitor import recv_monitor_message

_E = zmq.Event
_MECHANISM_MISMATCH = getattr(_E, "PROTOCOL_ERROR_ZMTP_MECHANISM_MISMATCH", 0x11000002)

# A peer that closes the connection mid-handshake: the client's next write or read fails with one of these.
_HUNG_UP = {errno.EPIPE, errno.ECONNRESET}

_ZAP_STATUS = {300: "a temporary error of the daemon's authenticator (ZAP status 300)",
               400: "the daemon refused this client's key (ZAP status 400: the key is not in the daemon's "
                    "allow-list)",
               500: "the daemon's authenticator failed (ZAP status 500)"}


def uses_curve(sock: zmq.Socket) -> bool:
    """True when the socket is a Curve client (its context or the caller set the Curve options)."""
    try:
        return sock.getsockopt(zmq.MECHANISM) == zmq.CURVE
    except zmq.ZMQError:
        return False


class ConnectionWatch:
    """Collects the connection events of one socket (see the module doc)."""

    def __init__(self, sock: zmq.Socket):
        self.sock = sock
        self.monitor = sock.get_monitor_socket()
        self.connected = 0            # TCP connections made
        self.retried = 0              # connection attempts that found nobody
        self.handshakes = 0           # ZMTP handshakes completed
        self.auth_status = None       # the last ZAP status of a refused handshake
        self.mechanism_mismatch = 0
        self.protocol_errors = 0
        self.no_detail = 0            # failed handshakes without a reason (Curve: the wrong server key)
        self.hung_up = 0              # ... of them, those the peer ended by closing the connection

    def poll(self) -> None:
        """Take the events queued so far."""
        if self.monitor is None:
            return
        while self.monitor.poll(0):
            try:
                event = recv_monitor_message(self.monitor, zmq.NOBLOCK)
            except zmq.Again:
                return
            kind, value = int(event["event"]), int(event["value"])
            if kind == _E.CONNECTED:
                self.connected += 1
            elif kind == _E.CONNECT_RETRIED:
                self.retried += 1
            elif kind == _E.HANDSHAKE_SUCCEEDED:
                self.handshakes += 1
            elif kind == _E.HANDSHAKE_FAILED_AUTH:
                self.auth_status = value
            elif kind == _E.HANDSHAKE_FAILED_PROTOCOL:
                if value == int(_MECHANISM_MISMATCH):
                    self.mechanism_mismatch += 1
                else:
                    self.protocol_errors += 1
            elif kind == _E.HANDSHAKE_FAILED_NO_DETAIL:
                self.no_detail += 1
                self.hung_up += value in _HUNG_UP

    def explain(self, endpoint: str, waited: float, curve: bool, wants: str = "") -> str:
        """Why nothing came from `endpoint` in `waited` seconds, as far as the handshake tells (``wants``: which
        of the daemon's endpoints the client needs, e.g. "publish", for the hint when the handshake worked)."""
        self.poll()
        head = f"no answer from {endpoint} within {waited:g} s"
        if self.auth_status is not None:
            why = _ZAP_STATUS.get(self.auth_status, f"the daemon refused the handshake (ZAP status "
                                                    f"{self.auth_status})")
            fix = (": on the daemon, `actseg keys allow CLIENT.key --clients-dir DIR` (its allowed_clients_dir) "
                   "and SIGHUP it" if self.auth_status == 400 else "")
            return f"{head}: {why}{fix}"
        if self.mechanism_mismatch:
            if curve:
                return (f"{head}: the daemon there does not use Curve, and this client does (leave out "
                        "--curve-key/--curve-server-key)")
            return (f"{head}: the daemon there requires Curve (give --curve-key CLIENT.key_secret and "
                    "--curve-server-key SERVER.key)")
        if self.hung_up and not curve and not self.handshakes:
            # A Curve daemon drops a plain client when it reads the client's greeting; whether the client reads the
            # daemon's greeting (a mechanism mismatch) or finds the connection closed first is a race.
            return (f"{head}: the daemon there closed the connection during the handshake, as a daemon that "
                    "requires Curve does (give --curve-key CLIENT.key_secret and --curve-server-key SERVER.key)")
        if self.no_detail and curve:
            return (f"{head}: the Curve handshake failed: --curve-server-key is probably not this daemon's public "
                    f"key (or {endpoint} is not the daemon's {wants + ' ' if wants else ''}endpoint)")
        if self.protocol_errors or self.no_detail:
            return f"{head}: the ZMTP handshake failed (is it an actseg daemon's endpoint?)"
        if self.handshakes:
            return (f"{head}: connected, but nothing came: is {endpoint} the daemon's "
                    f"{wants + ' ' if wants else ''}endpoint?")
        if self.connected:
            if curve:
                return (f"{head}: the daemon may refuse this key (check the allow-list) or be down: it accepted "
                        "the connection but the handshake did not complete")
            return f"{head}: it accepted the connection but the handshake did not complete"
        return f"{head}: nothing accepts connections there: is `actseg serve` running, on that address?"

    def close(self) -> None:
        if self.monitor is None:
            return
        try:
            self.sock.disable_monitor()
        except zmq.ZMQError:
            pass
        self.monitor.close(linger=0)
        self.monitor = None
