"""Writing results: strict JSON only, and output paths checked before any work.

Every JSON document the project writes goes through :func:`dumps`, which refuses
``NaN`` and ``inf`` (``allow_nan=False``): such a value is a bug upstream, never
something to hand to another program. :func:`check_output_path` runs before a long
command starts, so a bad ``--out`` costs nothing.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

from monitor.errors import MpmError

__all__ = ["check_output_path", "dumps", "non_finite_path", "write_text"]


def dumps(obj: Any, *, indent: int | None = 2) -> str:
    """``obj`` as strict JSON (``ValueError`` on ``NaN`` or ``inf``)."""
    return json.dumps(obj, indent=indent, allow_nan=False)


def non_finite_path(obj: Any, path: str = "") -> str | None:
    """The dotted path of the first ``NaN``/``inf`` in a JSON-ready ``obj``, else ``None``."""
    if isinstance(obj, float):
        return None if math.isfinite(obj) else path or "<value>"
    if isinstance(obj, dict):
        for key, value in obj.items():
            found = non_finite_path(value, f"{path}.{key}" if path else str(key))
            if found:
                return found
    elif isinstance(obj, list | tuple):
        for n, value in enumerate(obj):
            found = non_finite_path(value, f"{path}[{n}]")
            if found:
                return found
    return None


def check_output_path(path: str | Path, flag: str = "--out") -> Path:
    """``path`` if a file can be written there, else :class:`MpmError` naming ``flag``.

    The directory must exist and be writable; the path itself must not be a directory.
    An existing file is overwritten.
    """
    out = Path(path)
    if str(path) == "" or out.is_dir():
        raise MpmError(f"{flag} {path}: is a directory; give a file name")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise MpmError(f"{flag} {path}: directory {parent} does not exist")
    if out.exists() and not os.access(out, os.W_OK):
        raise MpmError(f"{flag} {path}: file is not writable")
    if not out.exists() and not os.access(parent, os.W_OK | os.X_OK):
        raise MpmError(f"{flag} {path}: directory {parent} is not writable")
    return out


def write_text(path: str | Path, text: str, flag: str = "--out") -> None:
    """Write ``text`` to ``path``; an OS error becomes :class:`MpmError` naming ``flag``."""
    try:
        Path(path).write_text(text)
    except OSError as err:
        raise MpmError(f"{flag} {path}: cannot write: {err.strerror or err}") from err
