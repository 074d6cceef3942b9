"""Reading a plugin's options (its ``[analysis.<kind>.<name>]`` table), for every plugin.

Each plugin declares ``checks = {key: (default, check)}``; a check returns the value
to use or raises ``ValueError``/``TypeError`` saying what it expected. Unknown keys
and failed checks become :class:`~monitor.errors.ConfigError` naming the plugin and
the key (the analysis builder adds the file and the table).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from monitor.errors import ConfigError

__all__ = ["Check", "choice", "number", "read_options"]

Check = Callable[[Any], Any]


def read_options(
    plugin: str, options: Mapping[str, Any], checks: Mapping[str, tuple[Any, Check]]
) -> dict[str, Any]:
    """Defaults overridden by ``options``, each value passed through its check."""
    out = {key: default for key, (default, _check) in checks.items()}
    for key, value in options.items():
        if key not in checks:
            known = ", ".join(sorted(checks))
            raise ConfigError(f"{plugin}: unknown option {key!r} (known: {known})")
        try:
            out[key] = checks[key][1](value)
        except (TypeError, ValueError) as err:
            raise ConfigError(f"{plugin}: option {key!r}: {err}") from err
    return out


def number(
    lo: float, hi: float = float("inf"), *, integer: bool = False, optional: bool = False
) -> Check:
    """A check for a number (an integer if ``integer``) in ``[lo, hi]``, or ``None``."""

    def check(value: Any) -> float | int | None:
        if value is None and optional:
            return None
        kinds = int if integer else int | float
        if isinstance(value, bool) or not isinstance(value, kinds):
            raise TypeError(f"expected {'an integer' if integer else 'a number'}, got {value!r}")
        if not lo <= value <= hi:
            raise ValueError(f"expected a value in [{lo}, {hi}], got {value!r}")
        return int(value) if integer else float(value)

    return check


def choice(*values: str) -> Check:
    """A check for one of ``values``."""

    def check(value: Any) -> str:
        if value not in values:
            raise ValueError(f"expected one of {values}, got {value!r}")
        return str(value)

    return check
