"""A plugin with a misspelt hook name (``detector`` for ``detectors``): rejected whole."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from monitor import hookimpl
from monitor.types import DetectorSpec, UpdaterSpec


def _never(options: Mapping[str, Any]) -> Any:
    raise AssertionError("never built")


@hookimpl
def mpm_register_detector(register: Callable[[DetectorSpec], None]) -> None:
    register(DetectorSpec("misspelt_detector", _never))


@hookimpl
def mpm_register_updaters(register: Callable[[UpdaterSpec], None]) -> None:
    register(UpdaterSpec("misspelt_updater", _never))
