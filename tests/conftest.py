"""Fixtures shared across the suite.

`daemon`: one real `actseg serve` process on loopback per test module (client/daemon_process.py picks free
ports and a scratch state directory, and stops it after the module's last test). A module says how it starts in a
module-level ``DAEMON`` dict of DaemonProcess keyword arguments - ``config`` (the TOML tables as a dict; the default
is a heartbeat every 0.1 s, so subscribers become ready quickly), ``args``, ``env``, ``metrics`` - or, when those
need other fixtures (a directory, keys), by overriding the ``daemon_options`` fixture.
"""
from __future__ import annotations

import pytest

QUICK_HEARTBEAT = {"heartbeat": {"interval": 0.1}}


@pytest.fixture(scope="module")
def daemon_options(request) -> dict:
    """DaemonProcess keyword arguments for this module's daemon (the module's DAEMON dict, else the defaults)."""
    return dict(getattr(request.module, "DAEMON", {}))


@pytest.fixture(scope="module")
def daemon(daemon_options):
    from actseg.client.daemon_process import DaemonProcess      # imported here: most modules start no daemon

    options = dict(daemon_options)
    config = options.pop("config", QUICK_HEARTBEAT)
    with DaemonProcess(config, **options) as d:
        yield d
