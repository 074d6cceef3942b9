"""Strict reading of TOML tables: unknown keys and wrong types name the key and file.

Shared by the scenario loader and the configuration loader so that both report
errors the same way (``file: key: problem``).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from monitor.errors import ConfigError

__all__ = ["TableReader", "read_toml"]


def read_toml(path: Path | str, *, text: str | None = None) -> dict[str, Any]:
    """Parse a TOML file (or ``text`` attributed to ``path``) with a clear error."""
    try:
        return tomllib.loads(text) if text is not None else tomllib.loads(Path(path).read_text())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror or err}") from err


class TableReader:
    """Typed access to one TOML table that remembers which keys were used.

    Call :meth:`done` at the end: any key not read is reported as unknown.
    """

    def __init__(self, data: Any, source: str, where: str = "") -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(f"{source}: {where or 'top level'}: expected a table")
        self.data = data
        self.source = source
        self.where = where
        self._used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.where}.{name}" if self.where else name

    def error(self, name: str, problem: str) -> ConfigError:
        return ConfigError(f"{self.source}: {self.key(name)}: {problem}")

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = None) -> Any:
        self._used.add(name)
        return self.data.get(name, default)

    def number(
        self,
        name: str,
        default: float | None = None,
        *,
        minimum: float | None = None,
        exclusive_minimum: float | None = None,
        maximum: float | None = None,
    ) -> float:
        self._used.add(name)
        if name not in self.data:
            if default is None:
                raise self.error(name, "required key is missing")
            return default
        value = self.data[name]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(name, f"expected a number, got {type(value).__name__} {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(name, f"must be finite, got {value}")
        if minimum is not None and value < minimum:
            raise self.error(name, f"must be >= {minimum}, got {value}")
        if exclusive_minimum is not None and value <= exclusive_minimum:
            raise self.error(name, f"must be > {exclusive_minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise self.error(name, f"must be <= {maximum}, got {value}")
        return value

    def integer(self, name: str, default: int | None = None, *, minimum: int | None = None) -> int:
        self._used.add(name)
        if name not in self.data:
            if default is None:
                raise self.error(name, "required key is missing")
            return default
        value = self.data[name]
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"expected an integer, got {type(value).__name__} {value!r}")
        if minimum is not None and value < minimum:
            raise self.error(name, f"must be >= {minimum}, got {value}")
        return int(value)

    def string(
        self, name: str, default: str | None = None, *, choices: tuple[str, ...] | None = None
    ) -> str:
        self._used.add(name)
        if name not in self.data:
            if default is None:
                raise self.error(name, "required key is missing")
            return default
        value = self.data[name]
        if not isinstance(value, str):
            raise self.error(name, f"expected a string, got {type(value).__name__} {value!r}")
        if choices is not None and value not in choices:
            raise self.error(name, f"must be one of {', '.join(choices)}; got {value!r}")
        return value

    def boolean(self, name: str, default: bool) -> bool:
        self._used.add(name)
        value = self.data.get(name, default)
        if not isinstance(value, bool):
            raise self.error(name, f"expected true or false, got {value!r}")
        return value

    def table(self, name: str) -> TableReader:
        self._used.add(name)
        return TableReader(self.data.get(name, {}), self.source, self.key(name))

    def array_of_tables(self, name: str) -> list[TableReader]:
        self._used.add(name)
        value = self.data.get(name, [])
        if not isinstance(value, list):
            raise self.error(name, "expected an array of tables ([[...]])")
        return [
            TableReader(item, self.source, f"{self.key(name)}[{n}]") for n, item in enumerate(value)
        ]

    def done(self) -> None:
        unknown = sorted(set(self.data) - self._used)
        if unknown:
            allowed = ", ".join(sorted(self._used)) or "none"
            raise self.error(unknown[0], f"unknown key (allowed here: {allowed})")
