"""The study report's JSON Schema (versioned, shipped in the package) and its check."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any

from monitor.output import non_finite_path

__all__ = ["REPORT_SCHEMA_VERSION", "report_schema", "validate_report"]

REPORT_SCHEMA_VERSION = 1


@cache
def report_schema(version: int = REPORT_SCHEMA_VERSION) -> dict[str, Any]:
    """The JSON Schema of report ``version``."""
    text = (resources.files("monitor") / "schemas" / f"report-{version}.json").read_text()
    schema: dict[str, Any] = json.loads(text)
    return schema


def validate_report(report: dict[str, Any]) -> None:
    """Raise ``jsonschema.ValidationError`` if ``report`` breaks its schema.

    JSON Schema cannot say "finite", and Python's ``float('nan')`` passes as a number,
    so ``NaN`` and ``inf`` are looked for first (``ValueError`` with the field's path).
    """
    import jsonschema

    bad = non_finite_path(report)
    if bad is not None:
        raise ValueError(f"report field {bad} is not a finite number")

    jsonschema.validate(report, report_schema(int(report.get("schema", REPORT_SCHEMA_VERSION))))
