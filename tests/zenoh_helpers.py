"""Helpers for tests that use real Zenoh sessions on loopback (multicast scouting off)."""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

from monitor.wire.transport import ZenohSettings


def free_endpoint() -> str:
    """A ``tcp/127.0.0.1:PORT`` endpoint on a port that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"tcp/127.0.0.1:{port}"


def peer(listen: str | None = None, connect: str | None = None) -> ZenohSettings:
    """Loopback peer settings listening on and/or connecting to one endpoint."""
    return ZenohSettings(
        listen=(listen,) if listen else (),
        connect=(connect,) if connect else (),
    )


def wait_for(condition: Callable[[], bool], timeout: float = 10.0, what: str = "") -> None:
    """Poll ``condition`` until it holds; fail after ``timeout`` seconds."""
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            raise TimeoutError(f"timed out after {timeout} s waiting for {what or condition}")
        time.sleep(0.005)
