"""The hooks plugins implement. One module, one marker pair (project ``mpm_monitor``).

Every hook is a *registration* hook, called once when the plugin manager is built:
a plugin calls ``register(spec)`` for each contribution. The analysis loop never
calls hooks; it calls the objects the specs' factories built.

Example plugin module (``Flatline`` follows the constructor convention of
:mod:`monitor.plugin_options`: ``Flatline(options)`` and ``Flatline.from_config(table)``)::

    from monitor import hookimpl
    from monitor.types import DetectorSpec

    @hookimpl
    def mpm_register_detectors(register):
        register(DetectorSpec("flatline", Flatline.from_config))
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import pluggy

from monitor.types import DetectorSpec, ExcitationCheckSpec, UpdaterSpec

if TYPE_CHECKING:
    from monitor.plans.types import PlannerSpec

PROJECT = "mpm_monitor"
"""The pluggy project name; also the entry-point group third-party plugins use."""

hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


class MpmSpecs:
    """Hook specifications of mpm-monitor."""

    @hookspec
    def mpm_register_excitation_checks(
        self, register: Callable[[ExcitationCheckSpec], None]
    ) -> None:
        """Register excitation checks: ``register(ExcitationCheckSpec(name, factory))``.

        Called once at start-up. ``factory(table)`` builds the check from its
        ``[analysis.excitation_checks.<name>]`` table of the configuration.
        """

    @hookspec
    def mpm_register_detectors(self, register: Callable[[DetectorSpec], None]) -> None:
        """Register detectors: ``register(DetectorSpec(name, factory))``.

        Called once at start-up. ``factory(table)`` builds the detector from its
        ``[analysis.detectors.<name>]`` table of the configuration.
        """

    @hookspec
    def mpm_register_updaters(self, register: Callable[[UpdaterSpec], None]) -> None:
        """Register updaters: ``register(UpdaterSpec(name, factory))``.

        Called once at start-up. ``factory(table)`` builds the updater from its
        ``[analysis.updaters.<name>]`` table of the configuration.
        """

    @hookspec
    def mpm_register_planners(self, register: Callable[[PlannerSpec], None]) -> None:
        """Register excitation planners: ``register(PlannerSpec(name, factory))``.

        Called once at start-up. ``factory(options)`` builds the planner from the
        ``[analysis.planners.<name>]`` options; the planner proposes a test
        (:class:`~monitor.plans.types.Plan`) for the elements a window left inconclusive.
        """
