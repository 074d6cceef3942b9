"""One analysis of a window: excitation check, detector, and (on request) updater.

The study and the daemon share this. The plugin objects are built once from the
configuration (:func:`build_analysis`); a plugin that raises while running is
isolated by the plugin host into a :class:`~monitor.errors.PluginError`, which is
reported in the result instead of stopping the caller.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from monitor.config import AnalysisConfig
from monitor.errors import ConfigError, PluginError
from monitor.plugin_manager import (
    GuardedDetector,
    GuardedExcitationCheck,
    GuardedUpdater,
    PluginHost,
    get_plugin_manager,
)
from monitor.types import DetectionResult, UpdateResult
from monitor.window import Window

__all__ = ["Analysis", "DetectionOutcome", "UpdateOutcome", "build_analysis"]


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
        except PluginError as err:
            return UpdateOutcome(self.config.updater, None, str(err), time.perf_counter() - t0)
        return UpdateOutcome(self.config.updater, result, None, time.perf_counter() - t0)


def build_analysis(
    config: AnalysisConfig, host: PluginHost | None = None, *, source: str = "<config>"
) -> Analysis:
    """Build the configured plugins.

    A bad plugin option raises :class:`~monitor.errors.ConfigError` naming the
    configuration file (``source``), the plugin's table and the key.
    """
    host = host or get_plugin_manager()

    def build(kind: str, name: str, builder: Any) -> Any:
        try:
            return builder(name, config.options_for(kind, name))
        except ConfigError as err:
            raise ConfigError(f"{source}: analysis.{kind}.{name}: {err}") from err

    return Analysis(
        excitation=build("excitation_checks", config.excitation, host.build_excitation_check),
        detector=build("detectors", config.detector, host.build_detector),
        updater=build("updaters", config.updater, host.build_updater),
        config=config,
    )
