"""Strict reading of TOML tables: unknown keys and wrong types name the key and file.

Shared by the scenario loader and the configuration loader so that both report
errors the same way (``file: key: problem``).
"""

from __future__ import annotations

import difflib
import json
import math
import re
import stat
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from monitor.errors import ConfigError

__all__ = ["MAX_FILE_BYTES", "TableReader", "read_text", "read_toml"]

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
MAX_FILE_BYTES = 1 << 20
"""Largest scenario or configuration file read (1 MiB; the bundled ones are < 4 KiB)."""


def read_text(path: Path | str) -> str:
    """The text of a regular UTF-8 file (a leading BOM is dropped), with clear errors.

    Directories, FIFOs, devices (``/dev/null``) and sockets are refused before they are
    opened (a FIFO would block), as are files over :data:`MAX_FILE_BYTES` and bytes
    that are not UTF-8.
    """
    p = Path(path)
    try:
        mode = p.stat().st_mode
    except FileNotFoundError as err:
        raise ConfigError(f"{path}: no such file") from err
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror or err}") from err
    if stat.S_ISDIR(mode):
        raise ConfigError(f"{path}: is a directory, expected a TOML file")
    if not stat.S_ISREG(mode):
        kind = "a FIFO" if stat.S_ISFIFO(mode) else "a device or socket"
        raise ConfigError(f"{path}: is {kind}, not a regular file; expected a TOML file")
    try:
        with p.open("rb") as handle:
            data = handle.read(MAX_FILE_BYTES + 1)
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror or err}") from err
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError(f"{path}: larger than {MAX_FILE_BYTES} bytes; not a scenario or config")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise ConfigError(
            f"{path}: not UTF-8 text (byte 0x{data[err.start]:02x} at offset {err.start}); "
            "TOML files must be UTF-8"
        ) from err


def read_toml(path: Path | str, *, text: str | None = None) -> dict[str, Any]:
    """Parse a TOML file (or ``text`` attributed to ``path``) with a clear error."""
    if text is None:
        text = read_text(path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err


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
        shown = name if _BARE_KEY.fullmatch(name) else json.dumps(name)
        return f"{self.where}.{shown}" if self.where else shown

    def error(self, name: str, problem: str) -> ConfigError:
        return ConfigError(f"{self.source}: {self.key(name)}: {problem}")

    def missing(self, name: str) -> ConfigError:
        """The error for a required key that is absent, pointing at a likely misspelling."""
        others = [k for k in self.data if isinstance(k, str) and k not in self._used]
        close = difflib.get_close_matches(name, others, n=1, cutoff=0.7)
        hint = f" (the file has {close[0]!r}: a misspelling?)" if close else ""
        return self.error(name, f"required key is missing{hint}")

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
                raise self.missing(name)
            return default
        value = self.data[name]
        allowed = _range_text(minimum, exclusive_minimum, maximum)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(name, f"expected {allowed}, got {_show(value)}")
        value = float(value)
        if (
            not math.isfinite(value)
            or (minimum is not None and value < minimum)
            or (exclusive_minimum is not None and value <= exclusive_minimum)
            or (maximum is not None and value > maximum)
        ):
            raise self.error(name, f"expected {allowed}, got {value!r}")
        return value

    def integer(
        self,
        name: str,
        default: int | None = None,
        *,
        minimum: int | None = None,
        maximum: int | None = None,
    ) -> int:
        self._used.add(name)
        if name not in self.data:
            if default is None:
                raise self.missing(name)
            return default
        value = self.data[name]
        lo = "" if minimum is None else f" >= {minimum}"
        hi = "" if maximum is None else f" <= {maximum}"
        allowed = f"an integer{lo}{' and' if lo and hi else ''}{hi}"
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"expected {allowed}, got {_show(value)}")
        if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
            raise self.error(name, f"expected {allowed}, got {value}")
        return int(value)

    def string(
        self, name: str, default: str | None = None, *, choices: tuple[str, ...] | None = None
    ) -> str:
        self._used.add(name)
        if name not in self.data:
            if default is None:
                raise self.missing(name)
            return default
        value = self.data[name]
        if not isinstance(value, str) or (choices is not None and value not in choices):
            what = "a string" if choices is None else "one of " + ", ".join(map(repr, choices))
            raise self.error(name, f"expected {what}, got {_show(value)}")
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
        unknown = sorted(str(k) for k in set(self.data) - self._used)
        if unknown:
            allowed = ", ".join(sorted(self._used)) or "none"
            close = difflib.get_close_matches(unknown[0], sorted(self._used), n=1, cutoff=0.7)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise self.error(unknown[0], f"unknown key (allowed here: {allowed}){hint}")


def _range_text(
    minimum: float | None, exclusive_minimum: float | None, maximum: float | None
) -> str:
    parts = []
    if minimum is not None:
        parts.append(f">= {minimum:g}")
    if exclusive_minimum is not None:
        parts.append(f"> {exclusive_minimum:g}")
    if maximum is not None:
        parts.append(f"<= {maximum:g}")
    return "a finite number" + (" " + " and ".join(parts) if parts else "")


def _show(value: Any) -> str:
    """A short description of a bad value for a message (type and a clipped repr)."""
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{type(value).__name__} {text}"
