"""Reading a plugin's options (its ``[analysis.<kind>.<name>]`` table), for every plugin.

Each plugin declares ``checks = {key: (default, check)}``; a check returns the value
to use or raises ``ValueError``/``TypeError`` saying what it expected. Unknown keys
and failed checks become :class:`OptionError` (a :class:`~monitor.errors.ConfigError`)
carrying the key and the problem; the analysis builder turns it into ``file:
analysis.<kind>.<name>.<key>: problem``, so the plugin's name is said once.

Bounds: :func:`number` takes closed or open ends (``number(0, 1, open_lo=True,
open_hi=True)`` is ``0 < x < 1``) and refuses ``NaN`` and infinities unless asked.
Some option names mean the same thing in every plugin and carry a project-wide
bound on top of the plugin's own check (:data:`STANDARD_BOUNDS`): a ``confidence``
is a probability strictly between 0 and 1.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Mapping
from typing import Any

from monitor.errors import ConfigError

__all__ = [
    "STANDARD_BOUNDS",
    "Check",
    "OptionError",
    "choice",
    "either",
    "flag",
    "number",
    "read_options",
]

Check = Callable[[Any], Any]


class OptionError(ConfigError):
    """A bad plugin option: ``key`` and ``problem``; ``str()`` adds the plugin's name."""

    def __init__(self, plugin: str, key: str, problem: str) -> None:
        self.plugin, self.key, self.problem = plugin, key, problem
        super().__init__(f"{plugin}: {key}: {problem}")


def number(
    lo: float,
    hi: float = math.inf,
    *,
    integer: bool = False,
    optional: bool = False,
    open_lo: bool = False,
    open_hi: bool = False,
    allow_inf: bool = False,
) -> Check:
    """A check for a finite number (an integer if ``integer``) between ``lo`` and ``hi``.

    Ends are included unless ``open_lo``/``open_hi``; ``optional`` also accepts
    ``None``; ``allow_inf`` accepts ``inf`` where the upper end is infinite (e.g.
    "no limit"). ``NaN`` is always refused.
    """
    left = f"({lo:g}" if open_lo else f"[{lo:g}"
    right = f"{hi:g})" if open_hi or math.isinf(hi) else f"{hi:g}]"
    what = f"{'an integer' if integer else 'a number'} in {left}, {right}"

    def check(value: Any) -> float | int | None:
        if value is None and optional:
            return None
        kinds = int if integer else int | float
        if isinstance(value, bool) or not isinstance(value, kinds):
            raise TypeError(f"expected {what}, got {value!r}")
        finite = math.isfinite(value) or (allow_inf and value == math.inf == hi)
        above = value > lo if open_lo else value >= lo
        below = value < hi if open_hi else value <= hi
        if not (finite and above and below):
            raise ValueError(f"expected {what}, got {value!r}")
        return int(value) if integer else float(value)

    return check


def choice(*values: str) -> Check:
    """A check for one of ``values``."""

    def check(value: Any) -> str:
        if value not in values:
            raise ValueError(f"expected one of {', '.join(map(repr, values))}, got {value!r}")
        return str(value)

    return check


def flag() -> Check:
    """A check for ``true`` or ``false``."""

    def check(value: Any) -> bool:
        if not isinstance(value, bool):
            raise TypeError(f"expected true or false, got {value!r}")
        return value

    return check


def either(*checks: Check) -> Check:
    """A check passing the value that the first of ``checks`` accepts, e.g.
    ``either(choice("auto"), number(0, integer=True))``; the error names them all."""

    def check(value: Any) -> Any:
        problems = []
        for one in checks:
            try:
                return one(value)
            except (TypeError, ValueError) as err:
                what = str(err).removesuffix(f", got {value!r}")
                problems.append(what.removeprefix("expected "))
        raise ValueError(f"expected {' or '.join(problems)}, got {value!r}")

    return check


STANDARD_BOUNDS: Mapping[str, Check] = {
    "confidence": number(0.0, 1.0, open_lo=True, open_hi=True),
}
"""Checks applied to these option names in every plugin, after the plugin's own."""


def read_options(
    plugin: str, options: Mapping[str, Any], checks: Mapping[str, tuple[Any, Check]]
) -> dict[str, Any]:
    """Defaults overridden by ``options``, each value passed through its check(s)."""
    out = {key: default for key, (default, _check) in checks.items()}
    for key, value in options.items():
        if key not in checks:
            known = ", ".join(sorted(checks)) or "none"
            close = difflib.get_close_matches(str(key), sorted(checks), n=1, cutoff=0.7)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise OptionError(plugin, key, f"unknown option (allowed: {known}){hint}")
        try:
            checked = checks[key][1](value)
            if key in STANDARD_BOUNDS:
                STANDARD_BOUNDS[key](checked)
            out[key] = checked
        except (TypeError, ValueError) as err:
            raise OptionError(plugin, key, str(err)) from err
    return out
