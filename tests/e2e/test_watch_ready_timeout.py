"""Issue 18 item 10: `actseg watch --ready-timeout` gives up (status 1) when no daemon heartbeat comes, unless
--wait; and a client the daemon refuses learns why from the handshake (ZAP status 400 reaches the client as
HANDSHAKE_FAILED_AUTH), not only "no answer" (real daemon processes on 127.0.0.1)."""
from __future__ import annotations

import subprocess
import sys
import time

import pytest

from actseg.client.cli.main import main as cli
from actseg.client.control import ControlClient
from actseg.client.curve import curve_context
from actseg.client.daemon_process import DaemonProcess, free_port
from actseg.client.errors import DaemonTimeout
from actseg.client.subscriber import Subscriber

WATCH = [sys.executable, "-m", "actseg.client.cli", "watch", "--jsonl", "-"]


def _watch(*argv, timeout=120):
    t0 = time.monotonic()
    proc = subprocess.run([*WATCH, *map(str, argv)], capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)
    return proc.returncode, proc.stderr.strip(), time.monotonic() - t0


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    d = tmp_path_factory.mktemp("curve")
    assert cli(["keys", "create", "server", "ok", "stranger", "--dir", str(d / "keys")]) == 0
    assert cli(["keys", "allow", str(d / "keys" / "ok.key"), "--clients-dir", str(d / "clients")]) == 0
    return d / "keys"


@pytest.fixture(scope="module")
def curve_daemon(keys):
    args = ["--curve-secret-key", str(keys / "server.key_secret"),
            "--curve-allowed-clients", str(keys.parent / "clients")]
    with DaemonProcess({"heartbeat": {"interval": 0.1}}, args=args) as d:
        yield d


def test_watch_without_a_daemon_gives_up_after_the_ready_timeout():
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    rc, err, wall = _watch("--from", endpoint, "--ready-timeout", "1.5", timeout=60)
    assert rc == 1
    assert err == (f"actseg watch: no answer from {endpoint} within 1.5 s: nothing accepts connections there: is "
                   "`actseg serve` running, on that address?; giving up (--wait keeps listening)")
    assert 1.5 <= wall < 45


def test_watch_wait_keeps_listening():
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    proc = subprocess.Popen([*WATCH, "--from", endpoint, "--ready-timeout", "0.5", "--wait", "--idle-timeout", "3"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    _out, err = proc.communicate(timeout=60)
    # it went on after the ready timeout, to be stopped by the idle timeout (also status 1)
    assert "still listening (--wait)" in err and "nothing for 3 s; giving up" in err
    assert proc.returncode == 1


def test_a_refused_curve_key_is_told_why(curve_daemon, keys):
    rc, err, _wall = _watch("--from", curve_daemon.publish, "--ready-timeout", "2",
                            "--curve-key", keys / "stranger.key_secret", "--curve-server-key", keys / "server.key")
    assert rc == 1
    assert (f"no answer from {curve_daemon.publish} within 2 s: the daemon refused this client's key (ZAP status "
            "400: the key is not in the daemon's allow-list)") in err
    assert "actseg keys allow" in err


def test_a_plain_client_of_a_curve_daemon_and_a_wrong_server_key_are_told_apart(curve_daemon, keys):
    rc, err, _ = _watch("--from", curve_daemon.publish, "--ready-timeout", "2")
    assert rc == 1 and "requires Curve" in err and "(give --curve-key CLIENT.key_secret" in err
    rc, err, _ = _watch("--from", curve_daemon.publish, "--ready-timeout", "2",
                        "--curve-key", keys / "ok.key_secret", "--curve-server-key", keys / "ok.key")
    assert rc == 1 and "--curve-server-key is probably not this daemon's public key" in err


def test_an_allowed_key_subscribes_and_the_api_says_why_for_the_others(curve_daemon, keys):
    ok = curve_context(keys / "ok.key_secret", keys / "server.key")
    with Subscriber(curve_daemon.publish, context=ok) as sub:
        assert sub.wait_ready(10)
    ok.term()
    stranger = curve_context(keys / "stranger.key_secret", keys / "server.key")
    with Subscriber(curve_daemon.publish, context=stranger) as sub:
        assert not sub.wait_ready(1.0)
        assert "ZAP status 400" in sub.not_ready_reason(1.0)
    with ControlClient(curve_daemon.control, context=stranger, timeout=1.0) as control:
        with pytest.raises(DaemonTimeout) as info:
            control.status()
    assert str(info.value).startswith(f"no answer to status from {curve_daemon.control} within 1 s: the daemon "
                                      "refused this client's key (ZAP status 400")
    stranger.term()
