"""The ``mpm`` command line. The only place that prints results or picks exit codes."""

from __future__ import annotations

import argparse
import difflib
import os
import re
import sys
import traceback
from collections.abc import Sequence
from typing import Any, NoReturn, cast

from monitor import __version__
from monitor.cli.analyse import add_analyse_command
from monitor.cli.bench import add_bench_command
from monitor.cli.bridge import add_bridge_command
from monitor.cli.compare import add_compare_command
from monitor.cli.demo import add_demo_command
from monitor.cli.deploy import add_certs_command, add_router_command, add_router_config_command
from monitor.cli.gate import add_gate_command
from monitor.cli.identify import add_parser as add_identify_command
from monitor.cli.keys import add_keys_command
from monitor.cli.model import add_model_command
from monitor.cli.plans import add_plans_command
from monitor.cli.plugins import add_plugins_command
from monitor.cli.replay import add_replay_command
from monitor.cli.service import add_monitor_command
from monitor.cli.sim import add_sim_command
from monitor.cli.store import add_store_command
from monitor.cli.study import add_scenarios_command, add_study_command
from monitor.errors import MpmError
from monitor.threads import limit_threads

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (``mpm study: error: ...``), exit 2,
    with a suggestion for a misspelt choice and the help of the command concerned."""

    def error(self, message: str) -> NoReturn:
        choice = re.match(r"argument \S+: invalid choice: '([^']*)' \(choose from (.*)\)", message)
        if choice:
            options = [c.strip(" '") for c in choice.group(2).split(",")]
            message += _did_you_mean(choice.group(1), options)
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")

    def parse_args(self, args: Any = None, namespace: Any = None) -> Any:
        """As argparse, but an unknown flag is reported by the subcommand it was given to."""
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:
            sub = getattr(self, "commands", {}).get(getattr(parsed, "command", None), self)
            flags = [o for a in sub._actions for o in a.option_strings]
            hint = _did_you_mean(extras[0].split("=", 1)[0], flags) if extras[0][:1] == "-" else ""
            sub.error(f"unrecognized arguments: {' '.join(extras)}{hint}")
        return parsed


def _did_you_mean(word: str, options: list[str]) -> str:
    close = difflib.get_close_matches(word, options, n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mpm", description="model-plant mismatch monitor for MPC")
    parser.add_argument("--version", action="version", version=f"mpm-monitor {__version__}")
    # Subparsers are _Parser too (one-line errors); typed as the plain parser they extend.
    sub = cast(
        "argparse._SubParsersAction[argparse.ArgumentParser]",
        parser.add_subparsers(dest="command", required=True),
    )

    add_study_command(sub)
    add_bench_command(sub)
    add_scenarios_command(sub)
    add_plugins_command(sub)
    add_compare_command(sub)
    add_monitor_command(sub)
    add_gate_command(sub)
    add_plans_command(sub)
    add_demo_command(sub)
    add_sim_command(sub)
    add_identify_command(sub)
    add_router_command(sub)
    add_router_config_command(sub)
    add_certs_command(sub)
    add_keys_command(sub)
    add_model_command(sub)
    add_analyse_command(sub)
    add_bridge_command(sub)
    add_store_command(sub)
    add_replay_command(sub)
    parser.commands = dict(sub.choices)  # type: ignore[attr-defined]
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``mpm``; the exit code: 0 done, 1 a failure to report, 2 bad input (one line)."""
    try:
        limit_threads()
    except ValueError as err:
        print(f"mpm: error: {err}", file=sys.stderr)
        return 2
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # --help, --version, or a bad flag (already printed)
        return stop.code if isinstance(stop.code, int) else 2
    try:
        code: int = args.func(args)
        return code
    except MpmError as err:
        print(f"mpm: error: {_one_line(str(err))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as stop:  # Ctrl-C (130), or SIGTERM where a command maps it (143)
        print("mpm: interrupted", file=sys.stderr)
        code = getattr(stop, "exit_code", 130)
        return code if isinstance(code, int) else 130
    except BrokenPipeError:
        return 1
    except Exception as err:  # a bug: say so in one line; the traceback on request
        if os.environ.get("MPM_DEBUG"):
            traceback.print_exc()
        print(
            f"mpm: internal error: {type(err).__name__}: {_one_line(str(err))} "
            "(please report it; MPM_DEBUG=1 shows the traceback)",
            file=sys.stderr,
        )
        return 1


def _one_line(text: str) -> str:
    return " ".join(text.split("\n")).strip()


if __name__ == "__main__":
    sys.exit(main())
