"""``--connect`` / ``--listen``: the Zenoh endpoints every command that talks Zenoh accepts.

They override the ``[zenoh]`` table's endpoints (:class:`~monitor.wire.transport.ZenohSettings`).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

from monitor.errors import ConfigError
from monitor.wire.transport import ZenohSettings, check_endpoint

__all__ = ["add_zenoh_arguments", "settings_from_args"]


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """``--connect`` / ``--listen`` (repeatable) overriding the ``[zenoh]`` endpoints."""
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )


def settings_from_args(settings: ZenohSettings, args: argparse.Namespace) -> ZenohSettings:
    """``settings`` with the endpoints given on the command line (if any) replacing them."""
    found: dict[str, tuple[str, ...]] = {}
    for name in ("connect", "listen"):
        values = getattr(args, name, None)
        if values:
            for v in values:
                check_endpoint(v, lambda problem, n=name: ConfigError(f"--{n}: {problem}"))
            found[name] = tuple(values)
    return replace(
        settings,
        connect=found.get("connect", settings.connect),
        listen=found.get("listen", settings.listen),
    )
