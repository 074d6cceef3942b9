"""Plugin options, typed once: a frozen dataclass per plugin, checked on construction.

A plugin's options are a :class:`PluginOptions` subclass whose fields are declared
with :func:`option` (the default and the check, in one place). The class is built
from the plugin's ``[analysis.<kind>.<name>]`` table with :meth:`PluginOptions.parse`
(unknown keys refused) or directly in code (``SensitivityOptions(step_rivals=False)``);
either way every field passes its check, so an options object is always valid.
Every plugin follows one constructor convention::

    class Flatline:
        def __init__(self, options: FlatlineOptions | None = None) -> None:
            self.options = given_or_default(FlatlineOptions, options)

        @classmethod
        def from_config(cls, table: Mapping[str, Any]) -> Flatline:
            return cls(FlatlineOptions.parse(table))

and registers ``from_config`` as its factory. A check returns the value to use or
raises ``ValueError``/``TypeError`` saying what it expected; unknown keys and failed
checks become :class:`OptionError` (a :class:`~monitor.errors.ConfigError`) carrying
the key and the problem, which the analysis builder turns into ``file:
analysis.<kind>.<name>.<key>: problem``.

Bounds: :func:`number` takes closed or open ends (``number(0, 1, open_lo=True,
open_hi=True)`` is ``0 < x < 1``) and refuses ``NaN`` and infinities unless asked.
Some option names mean the same thing in every plugin and carry a project-wide
bound on top of the plugin's own check (:data:`STANDARD_BOUNDS`): a ``confidence``
is a probability strictly between 0 and 1.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
from collections.abc import Callable, Iterator, Mapping
from typing import Any, ClassVar, Self, TypeVar

from monitor.errors import ConfigError

__all__ = [
    "STANDARD_BOUNDS",
    "Check",
    "OptionError",
    "PluginOptions",
    "choice",
    "either",
    "flag",
    "given_or_default",
    "number",
    "option",
    "read_options",
    "switch",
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


def switch() -> Check:
    """A check for an on/off option: ``true``/``false`` or, as older files say, ``1``/``0``."""

    def check(value: Any) -> bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, int) and value in (0, 1):
            return bool(value)
        raise TypeError(f"expected true or false (or 1 or 0), got {value!r}")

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


def _unknown(plugin: str, key: str, known: list[str]) -> OptionError:
    close = difflib.get_close_matches(str(key), known, n=1, cutoff=0.7)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    allowed = ", ".join(known) or "none"
    return OptionError(plugin, key, f"unknown option (allowed: {allowed}){hint}")


def _checked(plugin: str, key: str, value: Any, check: Check | None) -> Any:
    """``value`` through ``check`` and the standard bound of ``key``, as :class:`OptionError`."""
    try:
        out = value if check is None else check(value)
        if key in STANDARD_BOUNDS:
            STANDARD_BOUNDS[key](out)
    except (TypeError, ValueError) as err:
        raise OptionError(plugin, key, str(err)) from err
    return out


def option(default: Any, check: Check) -> Any:
    """A :class:`PluginOptions` field: its ``default`` and the ``check`` every value passes.

    ``default`` is immutable (a tuple, not a list): the options are frozen and hashable.
    """
    return dataclasses.field(default=default, metadata={"check": check})


@dataclasses.dataclass(frozen=True)
class PluginOptions(Mapping[str, Any]):
    """Base of every plugin's options: frozen, checked on construction, a read-only mapping.

    Subclasses are ``@dataclass(frozen=True)`` with :func:`option` fields and set
    ``plugin`` (the name errors start with, e.g. ``"sensitivity"``). The mapping view
    (``opts["threshold"]``, ``dict(opts)``) serves code that reads options by key and
    the documentation tables; new code reads attributes.
    """

    plugin: ClassVar[str] = "plugin"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = _checked(self.plugin, f.name, getattr(self, f.name), f.metadata.get("check"))
            object.__setattr__(self, f.name, value)

    @classmethod
    def parse(cls, table: Mapping[str, Any]) -> Self:
        """The options from a configuration table: defaults overridden by its keys.

        Raises :class:`OptionError` for an unknown key or a value its check refuses.
        """
        known = [f.name for f in dataclasses.fields(cls)]
        for key in table:
            if key not in known:
                raise _unknown(cls.plugin, key, sorted(known))
        return cls(**table)

    @classmethod
    def defaults(cls) -> dict[str, Any]:
        """Every option with its default, as a plain dict (the reference page's table)."""
        return dict(cls())

    def __getitem__(self, key: str) -> Any:
        if key in _field_names(type(self)):
            return getattr(self, key)
        raise KeyError(key)

    def __iter__(self) -> Iterator[str]:
        return iter(_field_names(type(self)))

    def __len__(self) -> int:
        return len(_field_names(type(self)))


@functools.cache
def _field_names(cls: type[PluginOptions]) -> dict[str, None]:
    """The option names of ``cls``, in declaration order (a dict: ordered, O(1) lookup)."""
    return dict.fromkeys(f.name for f in dataclasses.fields(cls))


OptionsT = TypeVar("OptionsT", bound=PluginOptions)


def given_or_default(options_type: type[OptionsT], options: OptionsT | None) -> OptionsT:
    """``options``, or ``options_type()`` (the defaults) when ``None``.

    Raises ``TypeError`` for anything else (a plain mapping belongs in the plugin's
    ``from_config``), so a constructor cannot silently skip the checks.
    """
    if options is None:
        return options_type()
    if not isinstance(options, options_type):
        raise TypeError(
            f"expected {options_type.__name__} or None, got {type(options).__name__} "
            "(build from a configuration table with the plugin's from_config)"
        )
    return options


def read_options(
    plugin: str, options: Mapping[str, Any], checks: Mapping[str, tuple[Any, Check]]
) -> dict[str, Any]:
    """Defaults overridden by ``options``, each value passed through its check(s).

    The untyped form, kept for plugins written before :class:`PluginOptions`; the
    built-in plugins and the plugin guide use :class:`PluginOptions`.
    """
    out = {key: default for key, (default, _check) in checks.items()}
    for key, value in options.items():
        if key not in checks:
            raise _unknown(plugin, key, sorted(checks))
        out[key] = _checked(plugin, key, value, checks[key][1])
    return out
