"""The zero-configuration bus on one machine: a well-known loopback endpoint.

A process given no endpoint (peer mode, no ``connect``/``listen``, no multicast
scouting) joins the machine's local bus: it tries to listen on
``tcp/127.0.0.1:LOCAL_PORT`` (the first process to start holds it), connects to that
same endpoint, and also listens on a free loopback port of its own. Zenoh's gossip
then tells every peer the others' own endpoints, so they link directly: the bus
outlives the process that holds the well-known port, and whoever retries the port
first after it left takes it over. Binding and connecting retry in the background,
so the start order does not matter.

Why this and not the other two ways: a router started on demand is one more process
to own, find and stop, and its death cuts everybody off; Zenoh's multicast scouting
needs a multicast-capable interface, which the loopback interface of most machines
and containers is not, and it answers on every interface unless pinned. A well-known
port on 127.0.0.1 needs neither and never listens outside loopback.

The port is 7447 (Zenoh's own default, so a local ``zenohd`` or ``mpm router`` on
7447 is joined as well); ``[zenoh] local_port`` or the ``MPM_ZENOH_LOCAL_PORT``
environment variable choose another (several independent buses on one machine,
e.g. test runs), 0 turns the local bus off (an isolated peer).
"""

from __future__ import annotations

import os
from typing import Any

from monitor.errors import ConfigError

__all__ = ["LOCAL_PORT", "LOCAL_PORT_ENV", "default_local_port", "local_bus_sections"]

LOCAL_PORT = 7447
LOCAL_PORT_ENV = "MPM_ZENOH_LOCAL_PORT"

_RETRY = {"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 1.5}


def _check_port(value: object, where: str) -> int:
    """``value`` as a TCP port 0-65535 (0: no local bus), else a :class:`ConfigError`."""
    try:
        port = int(str(value), 10) if not isinstance(value, bool) else -1
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise ConfigError(f"{where}: expected a port 1-65535, or 0 for no local bus, got {value!r}")
    return port


def default_local_port() -> int:
    """The well-known port: ``MPM_ZENOH_LOCAL_PORT`` if set, else :data:`LOCAL_PORT`."""
    text = os.environ.get(LOCAL_PORT_ENV)
    return LOCAL_PORT if text is None else _check_port(text.strip(), LOCAL_PORT_ENV)


def local_bus_sections(port: int) -> dict[str, Any]:
    """The ``listen`` and ``connect`` sections of a Zenoh config joining the local bus."""
    well_known = f"tcp/127.0.0.1:{port}"
    return {
        "listen": {
            "endpoints": [well_known, "tcp/127.0.0.1:0"],
            "exit_on_failure": False,  # the port held by another process: connect to it
            "retry": _RETRY,
        },
        "connect": {
            "endpoints": [well_known],
            "exit_on_failure": False,  # nobody holds it yet: keep trying in the background
            "timeout_ms": 0,
            "retry": _RETRY,
        },
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
    }
