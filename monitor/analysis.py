"""One analysis of a window: excitation check, detector, and (on request) updater.

The study and the daemon share this. The plugin objects are built once from the
configuration (:func:`build_analysis`); a plugin that raises while running is
isolated by the plugin host into a :class:`~monitor.errors.PluginError`, which is
reported in the result instead of stopping the caller.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from monitor.config import AnalysisConfig
from monitor.errors import ConfigError, PluginError
from monitor.output import non_finite_path
from monitor.plugin_manager import (
    GuardedDetector,
    GuardedExcitationCheck,
    GuardedUpdater,
    PluginHost,
    get_plugin_manager,
)
from monitor.plugin_options import OptionError
from monitor.types import DetectionResult, UpdateResult
from monitor.window import Window
from sim.model_file import element_names

__all__ = ["Analysis", "DetectionOutcome", "UpdateOutcome", "build_analysis", "check_plugin_tables"]

_BARE = re.compile(r"[A-Za-z0-9_-]+")


@dataclass(frozen=True)
class DetectionOutcome:
    """A detection result, or the error of the plugin that failed, with its duration."""

    detector: str
    result: DetectionResult | None
    error: str | None
    seconds: float

    @property
    def flagged(self) -> list[str]:
        return self.result.flagged if self.result else []

    @property
    def excitation_ok(self) -> bool:
        return bool(self.result and self.result.excitation.ok)

    def as_dict(self) -> dict[str, Any]:
        if self.result is None:
            return {"detector": self.detector, "error": self.error}
        return self.result.as_dict()


@dataclass(frozen=True)
class UpdateOutcome:
    updater: str
    result: UpdateResult | None
    error: str | None
    seconds: float

    def as_dict(self) -> dict[str, Any]:
        if self.result is None:
            return {"updater": self.updater, "error": self.error, "elements": {}}
        return self.result.as_dict()


@dataclass(frozen=True)
class Analysis:
    """The configured excitation check, detector and updater, ready to run."""

    excitation: GuardedExcitationCheck
    detector: GuardedDetector
    updater: GuardedUpdater
    config: AnalysisConfig

    def detect(self, window: Window) -> DetectionOutcome:
        t0 = time.perf_counter()
        try:
            excitation = self.excitation.check(window)
            result = self.detector.detect(window, excitation)
            _finite_result(self.config.detector, result.as_dict())
            _whole_model(self.config.detector, result.names, window)
        except PluginError as err:
            return DetectionOutcome(self.config.detector, None, str(err), time.perf_counter() - t0)
        return DetectionOutcome(self.config.detector, result, None, time.perf_counter() - t0)

    def update(self, window: Window, detection: DetectionOutcome) -> UpdateOutcome | None:
        """Re-identify the flagged elements; None when nothing is flagged or excitation failed."""
        if detection.result is None or not detection.flagged or not detection.excitation_ok:
            return None
        flagged: Sequence[str] = detection.flagged
        hints = {
            n: detection.result.estimates[n] for n in flagged if n in detection.result.estimates
        }
        t0 = time.perf_counter()
        try:
            result = self.updater.update(window, flagged, hints or None)
            _finite_result(self.config.updater, result.as_dict())
        except PluginError as err:
            return UpdateOutcome(self.config.updater, None, str(err), time.perf_counter() - t0)
        return UpdateOutcome(self.config.updater, result, None, time.perf_counter() - t0)


def _finite_result(plugin: str, figures: dict[str, Any]) -> None:
    """A plugin result holding NaN or inf counts as that plugin's failure."""
    bad = non_finite_path(figures)
    if bad is not None:
        raise PluginError(f"{plugin} returned a value that is not finite at {bad}")


_KINDS = {
    "excitation_checks": ("excitation", "excitation check"),
    "detectors": ("detector", "detector"),
    "updaters": ("updater", "updater"),
}


def _whole_model(plugin: str, names: Sequence[str], window: Window) -> None:
    """A detection result covers exactly the elements of the window's model."""
    n_cv, n_mv = window.model.shape
    if tuple(names) != element_names(n_cv, n_mv):
        raise PluginError(
            f"detector {plugin!r} returned verdicts on g11..{names[-1]}, "
            f"the model is {n_cv}x{n_mv} (g11..g{n_cv}{n_mv})"
        )


def _registered(host: PluginHost, kind: str) -> dict[str, Any]:
    return dict(getattr(host, kind))


def _option_error(source: str, kind: str, name: str, err: ConfigError) -> ConfigError:
    if isinstance(err, OptionError):
        key = err.key if _BARE.fullmatch(err.key) else json.dumps(err.key)
        return ConfigError(f"{source}: analysis.{kind}.{name}.{key}: {err.problem}")
    return ConfigError(f"{source}: analysis.{kind}.{name}: {err}")


def check_plugin_tables(
    config: AnalysisConfig, host: PluginHost | None = None, *, source: str = "<config>"
) -> None:
    """Check every ``[analysis.<kind>.<name>]`` table, selected or not.

    A table for a plugin that is not registered, or an option its plugin rejects,
    raises :class:`~monitor.errors.ConfigError` naming the file, the table and the
    key. A plugin that fails to build for another reason is left to the plugin host,
    which records it (``mpm plugins``); it only matters if it is selected.
    """
    host = host or get_plugin_manager()
    for kind, tables in config.options.items():
        _selector, label = _KINDS[kind]
        registered = _registered(host, kind)
        builder = getattr(host, f"build_{kind[:-1]}")
        for name, options in tables.items():
            if name not in registered:
                known = ", ".join(sorted(registered)) or "none"
                raise ConfigError(
                    f"{source}: analysis.{kind}.{name}: no {label} named {name!r} is "
                    f"registered (registered: {known}; see `mpm plugins`)"
                )
            try:
                builder(name, dict(options))
            except ConfigError as err:
                raise _option_error(source, kind, name, err) from err
            except PluginError:
                continue


def build_analysis(
    config: AnalysisConfig,
    host: PluginHost | None = None,
    *,
    source: str = "<config>",
    where: Mapping[str, str] | None = None,
) -> Analysis:
    """Build the configured plugins, after checking every plugin table.

    A bad plugin option raises :class:`~monitor.errors.ConfigError` naming the
    configuration file (``source``), the plugin's table and the key; a selected
    plugin that is not registered names ``analysis.<selector>`` (or the flag that
    chose it, from ``where``, e.g. ``{"detector": "--detector"}``).
    """
    host = host or get_plugin_manager()
    check_plugin_tables(config, host, source=source)
    where = where or {}

    def build(kind: str, name: str, builder: Any) -> Any:
        selector, label = _KINDS[kind]
        registered = _registered(host, kind)
        if name not in registered:
            key = where.get(selector, f"{source}: analysis.{selector}")
            known = ", ".join(sorted(registered)) or "none"
            raise ConfigError(
                f"{key}: no {label} named {name!r} (registered: {known}; see `mpm plugins`)"
            )
        try:
            return builder(name, config.options_for(kind, name))
        except ConfigError as err:
            raise _option_error(source, kind, name, err) from err

    return Analysis(
        excitation=build("excitation_checks", config.excitation, host.build_excitation_check),
        detector=build("detectors", config.detector, host.build_detector),
        updater=build("updaters", config.updater, host.build_updater),
        config=config,
    )
