"""MkDocs hook: the reference tables, rendered from the code that reads the files.

A page asks for a table with a marker line ``<!-- mpm:reference NAME -->``; the hook
replaces it with markdown built from the running code (the bundled configuration,
the plugins' accepted options and defaults, the scenario limits, the report schema,
the payload structs), so the reference cannot drift from what is validated. An
unknown name is an error, which ``mkdocs build --strict`` turns into a failed build.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import itertools
import json
import re
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from types import ModuleType
from typing import Any

MARKER = re.compile(r"^<!-- mpm:reference ([a-z-]+) -->$", re.MULTILINE)
ROOT = Path(__file__).resolve().parents[2]


def _rst(text: str) -> str:
    """Docstring markup (``x``, :func:`x`) as markdown code, on one line."""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"`\1`", " ".join(text.split()))
    return text.replace("``", "`").replace("|", "\\|")


def _cell(value: object) -> str:
    text = json.dumps(value, default=repr) if not isinstance(value, str) else f'"{value}"'
    return "`" + text.replace("|", "\\|") + "`"


def _fence(text: str, lang: str) -> str:
    return f"```{lang}\n{text.rstrip()}\n```"


def config_file() -> str:
    """The bundled ``mpm.toml``, every key with its default and comment."""
    from monitor.config import default_config_text

    return _fence(default_config_text(), "toml")


def plugin_options() -> str:
    """Per registered plugin: every option it accepts and its default."""
    from monitor.plugin_manager import get_plugin_manager

    host = get_plugin_manager()
    kinds: list[tuple[str, str, Mapping[str, Any], Callable[..., Any]]] = [
        (
            "excitation check",
            "excitation_checks",
            host.excitation_checks,
            host.build_excitation_check,
        ),
        ("detector", "detectors", host.detectors, host.build_detector),
        ("updater", "updaters", host.updaters, host.build_updater),
    ]
    out: list[str] = []
    for label, table, specs, build in kinds:
        for name, spec in sorted(specs.items()):
            options = _options_of(build(name).wrapped, f"{label} {name}")
            out.append(f"### `[analysis.{table}.{name}]`\n")
            source = host.source_of(label.replace(" ", "_"), name)  # type: ignore[arg-type]
            out.append(f"The {label} `{name}` (module `{source.module}`): {spec.description}.\n")
            out.append("| key | default |\n|---|---|")
            out.extend(f"| `{key}` | {_cell(value)} |" for key, value in sorted(options.items()))
            out.append("")
    return "\n".join(out)


def _options_of(plugin: object, what: str) -> dict[str, Any]:
    """A built plugin's options with their defaults, as a plain dict.

    Plugins keep them as ``self.options``: a mapping, a dataclass or a msgspec struct.
    Anything else fails the build, so a plugin that changes the convention is noticed.
    """
    import dataclasses

    import msgspec

    options = getattr(plugin, "options", None)
    if isinstance(options, Mapping):
        return dict(options)
    if dataclasses.is_dataclass(options) and not isinstance(options, type):
        return dataclasses.asdict(options)
    if isinstance(options, msgspec.Struct):
        return msgspec.structs.asdict(options)
    raise TypeError(f"{what}: no `options` mapping, dataclass or struct to document")


def _documented_constants(module: ModuleType) -> Iterator[tuple[str, object, str]]:
    """``(name, value, docstring)`` of each module constant followed by a string."""
    body = ast.parse(inspect.getsource(module)).body
    for stmt, after in itertools.pairwise(body):
        if not isinstance(stmt, ast.Assign | ast.AnnAssign):
            continue
        target = stmt.targets[0] if isinstance(stmt, ast.Assign) else stmt.target
        doc = ""
        if isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant):
            doc = _rst(str(after.value.value))
        if isinstance(target, ast.Name) and target.id.isupper() and not target.id.startswith("_"):
            yield target.id, getattr(module, target.id), doc


def _constants_table(module: ModuleType) -> str:
    rows = ["| constant | value | meaning |", "|---|---|---|"]
    for name, value, doc in _documented_constants(module):
        shown = f"{value:.6g}" if isinstance(value, float) else repr(value)
        rows.append(f"| `{name}` | `{shown}` | {doc} |")
    return "\n".join(rows)


def limits() -> str:
    """The bounds on scenario and configuration values (``sim/limits.py``)."""
    return _constants_table(importlib.import_module("sim.limits"))


def scenario_example() -> str:
    """The bundled ``gain-g21`` scenario file, verbatim."""
    return _fence((ROOT / "sim" / "scenarios" / "gain-g21.toml").read_text(), "toml")


def scenarios() -> str:
    """The bundled scenarios: duration, seed, set-point moves, mismatch, disturbances."""
    from sim.scenario import bundled_scenarios, load_scenario

    rows = [
        "| scenario | what | set-point moves | mismatch | disturbances |",
        "|---|---|---|---|---|",
    ]
    for name in bundled_scenarios():
        s = load_scenario(name)
        moves = ", ".join(
            f"{cv} {v:g} at {c.at_h:g} h" for c in s.setpoints for cv, v in c.values.items()
        )
        mism = ", ".join(m.element for m in s.mismatches) or "none"
        dist = ", ".join(f"{d.kind} on {d.cv}" for d in s.disturbances) or "none"
        rows.append(f"| `{name}` | {s.description} | {moves or 'none'} | {mism} | {dist} |")
    return "\n".join(rows)


def _schema_rows(node: Mapping[str, Any], path: str, depth: int) -> Iterator[str]:
    for key, sub in node.get("properties", {}).items():
        where = f"{path}.{key}" if path else key
        kind = sub.get("type", "object" if "properties" in sub else "")
        kind = " or ".join(kind) if isinstance(kind, list) else kind
        desc = " ".join(str(sub.get("description", "")).split()).replace("|", "\\|")
        req = "yes" if key in node.get("required", ()) else ""
        yield f"| `{where}` | {kind} | {req} | {desc} |"
        if depth > 1:
            yield from _schema_rows(sub, where, depth - 1)


def report_schema() -> str:
    """The study report's schema (``monitor/schemas/report-1.json``), three levels deep."""
    schema = json.loads((ROOT / "monitor" / "schemas" / "report-1.json").read_text())
    defs = schema.get("$defs", {})

    def resolve(node: Mapping[str, Any]) -> Mapping[str, Any]:
        ref = node.get("$ref", "")
        resolved = defs.get(ref.rsplit("/", 1)[-1], node) if ref else node
        props = {k: resolve(v) for k, v in resolved.get("properties", {}).items()}
        return {**node, **resolved, "properties": props} if props else {**resolved, **node}

    rows = ["| field | type | required | meaning |", "|---|---|---|---|"]
    rows.extend(_schema_rows(resolve(schema), "", 3))
    return "\n".join(rows)


def payloads() -> str:
    """Every stream payload's fields, from the msgspec structs the decoder uses."""
    import msgspec

    schema = importlib.import_module("monitor.wire.schema")
    names = ("Sample", "ModelMessage", "ApprovedModel", "ControllerEvent", "HistoryReply")
    out: list[str] = []
    for name in names:
        struct = getattr(schema, name)
        fields = msgspec.structs.fields(struct)
        doc = _rst((struct.__doc__ or "").split("\n\n")[0])
        out.append(f"### `{name}`\n\n{doc}\n")
        out.append("| field | type | default |\n|---|---|---|")
        for f in fields:
            kind = f.type.__name__ if isinstance(f.type, type) else str(f.type)
            kind = re.sub(r"\b[a-z_.]+\.([A-Za-z_]+)", r"\1", kind).replace("|", "\\|")
            default = "required" if f.required else _default(f)
            out.append(f"| `{f.encode_name}` | `{kind}` | {default} |")
        out.append("")
    out.append("Limits a decoder enforces before and while parsing:\n")
    out.append(_constants_table(schema))
    return "\n".join(out)


def _default(f: Any) -> str:
    import msgspec

    if f.default is msgspec.NODEFAULT:
        return "empty" if f.default_factory is not msgspec.NODEFAULT else "required"
    plain = isinstance(f.default, str | int | float | bool | type(None))
    return _cell(f.default if plain else repr(f.default))


RENDERERS: dict[str, Callable[[], str]] = {
    "config-file": config_file,
    "plugin-options": plugin_options,
    "limits": limits,
    "scenario-example": scenario_example,
    "scenarios": scenarios,
    "report-schema": report_schema,
    "payloads": payloads,
}


def on_page_markdown(markdown: str, **_: Any) -> str:
    """Replace each ``<!-- mpm:reference NAME -->`` line with its rendered table."""

    def render(match: re.Match[str]) -> str:
        name = match.group(1)
        if name not in RENDERERS:
            raise KeyError(f"unknown reference table {name!r}; known: {sorted(RENDERERS)}")
        return RENDERERS[name]()

    return MARKER.sub(render, markdown)
