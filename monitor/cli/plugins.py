"""``mpm plugins``: every plugin, where it comes from, what it registers, what is enabled.

The main CLI adds the subcommand with one call, ``add_plugins_command(sub)``; the
command prints a listing (or one JSON object with ``--json``) built by
:func:`plugins_report`, a pure function of a :class:`~monitor.plugin_manager.PluginHost`
and the ``[analysis]`` table, so it is testable without a subprocess.

Exit code: 0 when every plugin loaded and registered cleanly and the configuration's
selection and plugin tables are all usable; 1 when any failure or configuration
problem was recorded (a selected detector no plugin provides, a table for an
unregistered plugin, an option a plugin rejects), so that a deployment check (``mpm
plugins || alert``) catches a broken install. A malformed ``--config`` file raises
:class:`~monitor.errors.ConfigError`, which ``mpm`` maps to 2 like every other command.

Each contribution lists its options with their defaults, read from the options
dataclass of a plugin built with an empty table (:mod:`monitor.plugin_options`); a
plugin that keeps no such dataclass, or fails to build, lists none.

Plugins are imported only when the command runs, never when the subcommand is added,
so a broken plugin cannot break ``mpm --help`` or the other commands.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from monitor.config import AnalysisConfig
    from monitor.plugin_manager import Kind, PluginHost

__all__ = ["add_plugins_command", "configured_names", "plugins_report", "run_plugins_command"]

_LABELS = {"excitation_check": "excitation check", "detector": "detector", "updater": "updater"}


def add_plugins_command(
    subparsers: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """Add ``plugins`` to ``subparsers``; the parsed namespace's ``func`` runs it."""
    parser = subparsers.add_parser(
        "plugins",
        help="list loaded plugins, what they register, and what the configuration enables",
        description=(
            "List every plugin of group mpm_monitor (built-in and third-party): where it "
            "comes from, the detectors, updaters and excitation checks it registers, which "
            "of them the [analysis] configuration selects, and any load failures. "
            "Exit code 1 if any plugin failed."
        ),
    )
    parser.add_argument("--config", help="mpm.toml whose [analysis] selection to show")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run_plugins_command)
    return parser


def run_plugins_command(args: argparse.Namespace) -> int:
    """Load the plugins and the configuration, print the report; 1 if any plugin failed."""
    from monitor.config import load_config
    from monitor.plugin_manager import get_plugin_manager

    config = load_config(args.config)
    report = plugins_report(get_plugin_manager(), config.analysis, config.source)
    text = json.dumps(report, indent=2) if args.json else format_report(report)
    sys.stdout.write(text + "\n")
    return 0 if report["ok"] else 1


def configured_names(analysis: AnalysisConfig) -> dict[Kind, str | None]:
    """The contribution name the configuration selects, per kind (``None``: not set).

    The excitation check is ``[analysis] excitation = "<name>"``.
    """
    return {
        "excitation_check": analysis.excitation or None,
        "detector": analysis.detector,
        "updater": analysis.updater,
    }


def plugins_report(host: PluginHost, analysis: AnalysisConfig, source: str) -> dict[str, Any]:
    """The JSON-ready report: plugins (with contributions), the selection, failures."""
    from monitor.plugin_manager import KINDS

    selected = configured_names(analysis)
    specs: dict[Kind, Mapping[str, Any]] = {
        "excitation_check": host.excitation_checks,
        "detector": host.detectors,
        "updater": host.updaters,
    }
    plugins = []
    for info in host.plugins_info():
        row = info.as_dict()
        row["contributions"] = [
            {
                "kind": kind,
                "name": name,
                "enabled": selected[kind] == name,
                "description": specs[kind][name].description,
                "options": _default_options(specs[kind][name]),
            }
            for kind in KINDS
            for name in info.contributions.get(kind, ())
        ]
        plugins.append(row)
    configured = {
        kind: {
            "name": name,
            "plugin": host.source_of(kind, name).plugin
            if name is not None and name in specs[kind]
            else None,
        }
        for kind, name in selected.items()
    }
    problems = [
        f"{source}: analysis.{_SELECTORS[kind]}: no {_LABELS[kind]} named {sel['name']!r}"
        for kind, sel in configured.items()
        if sel["name"] is not None and sel["plugin"] is None
    ]
    problems.extend(_table_problems(host, analysis, source))
    failures = [f.as_dict() for f in host.failures]
    return {
        "config": source,
        "ok": not failures and not problems,
        "plugins": plugins,
        "configured": configured,
        "config_problems": problems,
        "failures": failures,
    }


_SELECTORS = {"excitation_check": "excitation", "detector": "detector", "updater": "updater"}


def _default_options(spec: Any) -> dict[str, Any] | None:
    """The defaults of the options dataclass of ``spec``'s plugin built from an empty
    table, JSON-ready; ``None`` if it keeps no :class:`PluginOptions` or fails to build."""
    from monitor.plugin_options import PluginOptions

    try:
        options = getattr(spec.factory({}), "options", None)
    except Exception:  # the build failure is not this listing's to report
        return None
    if not isinstance(options, PluginOptions):
        return None
    loaded: dict[str, Any] = json.loads(json.dumps(type(options).defaults(), default=repr))
    return loaded


def _table_problems(host: PluginHost, analysis: AnalysisConfig, source: str) -> list[str]:
    """Every plugin table's problem (unregistered plugin, rejected option), one per table."""
    from dataclasses import replace

    from monitor.analysis import check_plugin_tables
    from monitor.errors import ConfigError

    problems = []
    for kind, tables in analysis.options.items():
        for name, options in tables.items():
            one = replace(analysis, options={kind: {name: options}})
            try:
                check_plugin_tables(one, host, source=source)
            except ConfigError as err:
                problems.append(str(err))
    return problems


def _option_lines(options: Mapping[str, Any], width: int = 100) -> list[str]:
    """``options: key = value, ...`` wrapped at ``width`` between pairs (``None``: unset)."""
    pairs = [f"{k} = {'unset' if v is None else json.dumps(v)}" for k, v in options.items()]
    lines, line = [], " " * 6 + "options:"
    for pair in pairs:
        if len(line) + len(pair) + 3 > width and line.strip() != "options:":
            lines.append(line + ",")
            line = " " * 15 + pair
        else:
            line += (", " if line.strip() != "options:" else " ") + pair
    return [*lines, line]


def format_report(report: Mapping[str, Any]) -> str:
    """The report as the human-readable listing ``mpm plugins`` prints."""
    lines = [f"plugins ({len(report['plugins'])}):"]
    for row in report["plugins"]:
        dist = f"{row['distribution']} {row['version']}" if row["distribution"] else "direct"
        state = "" if row["loaded"] else "  NOT LOADED (see failures)"
        lines.append(f"  {row['name']}  [{dist}]  {row['module']}{state}")
        if row["path"]:
            lines.append(f"      {row['path']}")
        for c in row["contributions"]:
            mark = "  [enabled]" if c["enabled"] else ""
            desc = f"  {c['description']}" if c["description"] else ""
            lines.append(f"    {_LABELS[c['kind']]:16s} {c['name']}{mark}{desc}")
            if c.get("options"):
                lines.extend(_option_lines(c["options"]))
        if row["loaded"] and not row["contributions"]:
            lines.append("    (registers nothing)")
    lines.append(f"configuration ({report['config']}):")
    for kind, sel in report["configured"].items():
        if sel["name"] is None:
            where = "not set"
        elif sel["plugin"] is None:
            where = "not provided by any plugin"
        else:
            where = f"from plugin {sel['plugin']}"
        lines.append(f"  {_LABELS[kind]:16s} {sel['name'] or '-'}  ({where})")
    problems = report["config_problems"]
    lines.append(f"configuration problems ({len(problems)}):" if problems else "problems: none")
    lines.extend(f"  {p}" for p in problems)
    failures = report["failures"]
    lines.append(f"failures ({len(failures)}):" if failures else "failures: none")
    lines.extend(f"  {f['plugin']} [{f['stage']}] {f['error']}" for f in failures)
    return "\n".join(lines)
