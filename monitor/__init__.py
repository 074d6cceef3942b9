"""mpm-monitor: model-plant mismatch detection and model update for MPC.

Plugins import what they need from here::

    from monitor import hookimpl
"""

from __future__ import annotations

__version__ = "0.1.0"
