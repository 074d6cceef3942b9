"""The study report's JSON Schema (versioned, shipped in the package) and its check."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any

__all__ = ["REPORT_SCHEMA_VERSION", "report_schema", "validate_report"]

REPORT_SCHEMA_VERSION = 1


@cache
def report_schema(version: int = REPORT_SCHEMA_VERSION) -> dict[str, Any]:
    """The JSON Schema of report ``version``."""
    text = (resources.files("monitor") / "schemas" / f"report-{version}.json").read_text()
    schema: dict[str, Any] = json.loads(text)
    return schema


def validate_report(report: dict[str, Any]) -> None:
    """Raise ``jsonschema.ValidationError`` if ``report`` breaks its schema."""
    import jsonschema

    jsonschema.validate(report, report_schema(int(report.get("schema", REPORT_SCHEMA_VERSION))))
