"""mpm-monitor: model-plant mismatch detection and model update for MPC.

Plugins import what they need from here::

    from monitor import hookimpl

``hookimpl`` is resolved lazily so that importing a low-level module (``sim`` uses
``monitor.errors``) does not pull in the plugin layer.
"""

from __future__ import annotations

from typing import Any

__all__ = ["__version__", "hookimpl"]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    if name == "hookimpl":
        from monitor.hookspecs import hookimpl

        return hookimpl
    raise AttributeError(f"module 'monitor' has no attribute {name!r}")
