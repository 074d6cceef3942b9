"""Run-time guards around built plugin objects: one failing plugin never takes the caller down.

:meth:`~monitor.plugin_manager.PluginHost.build_detector`, ``build_updater`` and
``build_excitation_check`` return these wrappers, not the plugin's own object: the
analysis calls third-party code on every window, and a bug there must cost one
result, not the study or the daemon.

Runtime contract. A call that raises any :class:`Exception` (not
``KeyboardInterrupt`` or ``SystemExit``), or returns the wrong result type, is logged,
recorded (stage ``run``, see :mod:`monitor.plugin_manager`) and re-raised as one
:class:`PluginRunError` (a :class:`~monitor.errors.PluginError`) that names the
contribution and its plugin and chains the original exception. The caller (the
study, the daemon) catches ``PluginError``, records "detector X failed: ..." and
carries on.

The wrappers live apart from loading and registration, which never run plugin
objects; :mod:`monitor.plugin_manager` re-exports them.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, cast

from monitor.errors import PluginError
from monitor.types import DetectionResult, ExcitationResult, UpdateResult
from monitor.window import Window

if TYPE_CHECKING:
    from monitor.plugin_records import Kind, PluginSource

__all__ = ["GuardedDetector", "GuardedExcitationCheck", "GuardedUpdater", "PluginRunError"]

_log = logging.getLogger(__name__)


class PluginRunError(PluginError):
    """A built plugin object failed when called; ``__cause__`` is the original error."""

    def __init__(self, message: str, *, kind: Kind, name: str, plugin: str) -> None:
        super().__init__(message)
        self.kind = kind
        self.name = name
        self.plugin = plugin


def _error_text(err: BaseException) -> str:
    return f"{type(err).__name__}: {err}"


@dataclass(eq=False)
class _Guard:
    """Shared run-time isolation of the three wrappers; ``wrapped`` is the plugin's object."""

    kind: ClassVar[Kind]
    name: str
    wrapped: Any
    source: PluginSource
    _record: Callable[[Kind, str, PluginSource, str], None] = field(repr=False)

    def _call(self, expect: type, fn: Callable[..., Any], *args: Any) -> Any:
        what = f"{self.kind} {self.name!r} ({self.source.describe()})"
        cause: Exception | None = None
        try:
            result = fn(*args)
        except Exception as err:
            _log.error("%s failed", what, exc_info=True)
            cause, text = err, _error_text(err)
        else:
            if isinstance(result, expect):
                return result
            text = f"returned {type(result).__name__}, not {expect.__name__}"
            _log.error("%s %s", what, text)
        self._record(self.kind, self.name, self.source, f"{self.kind} {self.name!r}: {text}")
        raise PluginRunError(
            f"{what} failed: {text}", kind=self.kind, name=self.name, plugin=self.source.plugin
        ) from cause


class GuardedExcitationCheck(_Guard):
    """An :class:`~monitor.types.ExcitationCheck` whose failures raise :class:`PluginRunError`."""

    kind: ClassVar[Kind] = "excitation_check"

    def check(self, window: Window) -> ExcitationResult:
        return cast(ExcitationResult, self._call(ExcitationResult, self.wrapped.check, window))


class GuardedDetector(_Guard):
    """A :class:`~monitor.types.Detector` whose failures raise :class:`PluginRunError`."""

    kind: ClassVar[Kind] = "detector"

    def detect(self, window: Window, excitation: ExcitationResult) -> DetectionResult:
        return cast(
            DetectionResult, self._call(DetectionResult, self.wrapped.detect, window, excitation)
        )


class GuardedUpdater(_Guard):
    """An :class:`~monitor.types.Updater` whose failures raise :class:`PluginRunError`."""

    kind: ClassVar[Kind] = "updater"

    def update(
        self,
        window: Window,
        flagged: Sequence[str],
        hints: Mapping[str, Mapping[str, float]] | None = None,
    ) -> UpdateResult:
        return cast(
            UpdateResult, self._call(UpdateResult, self.wrapped.update, window, flagged, hints)
        )
