"""Keep DDS traffic off real networks: ROS tests run only in a loopback-only namespace.

DDS discovery multicasts on every interface, so the tests in this folder are skipped unless
loopback is the only network interface, as inside the namespace that ``make test`` creates
(``unshare -rn`` with ``lo`` up).
"""

import os
import socket

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))


def loopback_only():
    """Return whether ``lo`` is the only network interface this process can see."""
    return [name for _, name in socket.if_nameindex()] == ['lo']


def pytest_collection_modifyitems(config, items):
    if loopback_only():
        return
    skip = pytest.mark.skip(
        reason='DDS test outside a loopback-only network namespace: run it with make test')
    for item in items:
        if str(item.fspath).startswith(HERE + os.sep):
            item.add_marker(skip)
