"""``make run``'s launcher refuses ports in use instead of linking the app to another cell's
3D view (viser moves to the next free port by itself)."""

from __future__ import annotations

import socket

import pytest

from sim import launch
from tests.conftest import free_port


def test_a_view_port_in_use_stops_the_launch_with_its_name():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        taken = busy.getsockname()[1]
        with pytest.raises(SystemExit) as stop:
            launch.main(["--port", str(free_port()), "--view-port", str(taken)])
    message = str(stop.value)
    assert f"{taken} (the 3D view" in message and "VIEW_PORT" in message


def test_a_service_port_in_use_stops_it_too_and_a_free_one_does_not():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        taken = busy.getsockname()[1]
        assert launch.port_taken("127.0.0.1", taken)
        with pytest.raises(SystemExit, match=f"{taken} \\(the service"):
            launch.main(["--port", str(taken), "--no-cell"])
    assert not launch.port_taken("127.0.0.1", free_port())
