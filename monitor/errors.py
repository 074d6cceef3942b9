"""Exceptions raised by mpm-monitor.

::

    MpmError
     +-- ConfigError (ValueError)      a config or scenario file is malformed
     +-- PluginError                   a plugin failed to load or register
     +-- SolverError (RuntimeError)    the QP back end failed

Only the CLI turns these into exit codes.
"""

from __future__ import annotations

__all__ = ["ConfigError", "MpmError", "PluginError", "SolverError"]


class MpmError(Exception):
    """Base class of every error mpm-monitor raises on purpose."""


class ConfigError(MpmError, ValueError):
    """A configuration or scenario file is malformed; the message names file and key."""


class PluginError(MpmError):
    """A plugin could not be loaded or registered."""


class SolverError(MpmError, RuntimeError):
    """The QP solver returned no usable solution."""
