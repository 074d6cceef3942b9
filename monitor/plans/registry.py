"""The planners the installed plugins register (hook ``mpm_register_planners``).

Planners come through the same plugin host, entry-point group and pluggy manager as
detectors and updaters; this module calls their registration hook on the host's
manager and builds the one asked for.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from monitor.errors import PluginError
from monitor.plans.types import Planner, PlannerSpec
from monitor.plugin_manager import PluginHost, get_plugin_manager

__all__ = ["DEFAULT_PLANNER", "build_planner", "registered_planners"]

DEFAULT_PLANNER = "closed_loop_steps"


def registered_planners(host: PluginHost | None = None) -> dict[str, PlannerSpec]:
    """Every planner the loaded plugins register, by name (the first of a name wins)."""
    host = host or get_plugin_manager()
    specs: dict[str, PlannerSpec] = {}

    def register(spec: PlannerSpec) -> None:
        if not isinstance(spec, PlannerSpec) or not spec.name or not callable(spec.factory):
            raise PluginError(f"register() for planners takes a PlannerSpec, got {spec!r}")
        specs.setdefault(spec.name, spec)

    for impl in host.plugin_manager.hook.mpm_register_planners.get_hookimpls()[::-1]:
        impl.function(register)
    return specs


def build_planner(
    name: str = DEFAULT_PLANNER,
    options: Mapping[str, Any] | None = None,
    host: PluginHost | None = None,
) -> Planner:
    """Build planner ``name`` with ``options``; :class:`PluginError` if none is registered."""
    specs = registered_planners(host)
    if name not in specs:
        known = ", ".join(sorted(specs)) or "none"
        raise PluginError(f"no planner named {name!r} (registered: {known})")
    planner = specs[name].factory(dict(options or {}))
    if not isinstance(planner, Planner):
        raise PluginError(f"factory of planner {name!r} returned {type(planner).__name__}")
    return planner
