"""sd_notify against a real unix datagram socket (path and abstract namespace) and the watchdog interval."""
import os
import socket

from actseg.service.daemon.sdnotify import SystemdNotifier


def test_notify_to_a_path_socket(tmp_path):
    path = str(tmp_path / "notify")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind(path)
        server.settimeout(2)
        n = SystemdNotifier({"NOTIFY_SOCKET": path})
        assert n.enabled and n.ready("up") and n.watchdog() and n.stopping()
        assert server.recv(256) == b"READY=1\nSTATUS=up"
        assert server.recv(256) == b"WATCHDOG=1"
        assert server.recv(256) == b"STOPPING=1"
        n.close()


def test_notify_to_an_abstract_socket():
    name = f"actseg-test-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind("\0" + name)
        server.settimeout(2)
        n = SystemdNotifier({"NOTIFY_SOCKET": "@" + name})
        assert n.ready()
        assert server.recv(64) == b"READY=1"
        n.close()


def test_without_notify_socket_everything_is_a_noop():
    n = SystemdNotifier({})
    assert not n.enabled and not n.ready() and n.watchdog_interval is None


def test_a_vanished_socket_is_not_fatal(tmp_path):
    n = SystemdNotifier({"NOTIFY_SOCKET": str(tmp_path / "gone")})
    assert n.ready() is False and n.watchdog() is False


def test_watchdog_interval_is_half_the_timeout_and_respects_the_pid():
    assert SystemdNotifier({"WATCHDOG_USEC": "2000000"}).watchdog_interval == 1.0
    assert SystemdNotifier({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}).watchdog_interval == 1.0
    assert SystemdNotifier({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}).watchdog_interval is None
    assert SystemdNotifier({"WATCHDOG_USEC": "junk"}).watchdog_interval is None
