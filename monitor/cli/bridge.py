"""``mpm bridge opcua --config site.toml``: a site's OPC UA tags onto the plant's keys.

The site file names the server, the tag map and the model file (see
:mod:`monitor.bridge.site`); lines on stdout are JSON events (``ready``,
``opcua_connected``, ``opcua_lost``, ``stopped`` with the counts).
"""

from __future__ import annotations

import argparse

__all__ = ["add_bridge_command"]


def _cmd_opcua(args: argparse.Namespace) -> int:
    from monitor.bridge.site import load_site
    from monitor.errors import ConfigError

    site = load_site(args.config)
    try:
        from monitor.bridge.opcua import OpcUaBridge
    except ImportError as err:  # asyncua is an extra
        raise ConfigError(
            f"mpm bridge opcua needs asyncua (pip install 'mpm-monitor[opcua]'): {err}"
        ) from err
    return OpcUaBridge(site).run()


def add_bridge_command(
    sub: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """Add ``bridge`` (``opcua``) to ``sub``."""
    parser = sub.add_parser("bridge", help="bridge a site's systems onto the plant's keys")
    kinds = parser.add_subparsers(dest="bridge_kind", required=True)
    p = kinds.add_parser("opcua", help="subscribe to OPC UA tags, publish on the model's grid")
    p.add_argument("--config", required=True, help="site.toml: server, tag map, model file")
    p.set_defaults(func=_cmd_opcua)
    return parser
