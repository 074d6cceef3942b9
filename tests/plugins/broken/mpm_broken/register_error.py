"""A plugin whose detector registration raises; its excitation check still registers."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from monitor import hookimpl
from monitor.types import DetectorSpec, ExcitationCheckSpec


def _never(options: Mapping[str, Any]) -> Any:
    raise AssertionError("never built")


@hookimpl
def mpm_register_detectors(register: Callable[[DetectorSpec], None]) -> None:
    register(DetectorSpec("half_registered", _never))
    raise KeyError("registration broken on purpose")


@hookimpl
def mpm_register_excitation_checks(register: Callable[[ExcitationCheckSpec], None]) -> None:
    register(ExcitationCheckSpec("broken_register_check", _never))
