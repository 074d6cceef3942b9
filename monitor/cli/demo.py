"""The ``mpm demo`` subcommand: its options, signals and the one-line summary.

The demo itself (children, waits, figures) is :func:`monitor.demo.run.run_demo`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from monitor.demo.run import DemoOptions, run_demo, settling_text

__all__ = ["add_demo_command"]


class Interrupted(KeyboardInterrupt):
    """A stop by signal; ``mpm`` exits with ``exit_code`` (128 + the signal: 130, 143)."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"signal {signum}")
        self.exit_code = 128 + signum


def _interruptible(func: Any, *args: Any) -> Any:
    """``func(*args)`` with SIGINT and SIGTERM turned into :class:`Interrupted`, so the
    ``finally`` that stops the children runs either way.

    SIGINT gets an explicit handler too: a process started with SIGINT ignored (as a
    shell starts background jobs) never gets Python's default Ctrl-C handler.
    """
    import signal

    def _interrupt(signum: int, frame: Any) -> None:
        raise Interrupted(signum)

    stops = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, _interrupt) for s in stops}
    try:
        return func(*args)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _cmd_demo(args: argparse.Namespace) -> int:
    opts = DemoOptions(
        scenario=args.scenario,
        router=args.router,
        secure=args.secure,
        state_dir=Path(args.state_dir) if args.state_dir else None,
        rrd=Path(args.rrd) if args.rrd else None,
        config=args.config,
    )
    from monitor.demo.children import ChildError

    try:
        report = _interruptible(run_demo, opts)
    except ChildError as err:  # the story did not finish: a failure to report, exit 1
        print(f"mpm demo: {err}", file=sys.stderr)
        if args.json:
            failed = {"schema": 1, "scenario": args.scenario, "outcome": "failed"}
            sys.stdout.write(json.dumps({**failed, "error": str(err)}, indent=2) + "\n")
        return 1
    if args.json:
        sys.stdout.write(json.dumps(report, indent=2) + "\n")
    elif report["outcome"] != "detected":
        sys.stdout.write(
            f"{report['plant']}: {report['outcome'].replace('-', ' ')}: {report['reason']}; "
            f"{report['analyses']} analyses, nothing approved\n"
        )
    else:
        s = report["load_settling_h"]
        sys.stdout.write(
            f"{report['plant']}: detected {', '.join(report['detected'])} "
            f"{report['detection_latency']['plant_h']:.2f} h after the set-point move; "
            f"proposal {report['proposal']['id']} "
            f"{'approved' if report['approved'] else 'not approved'}; "
            f"model versions {[m['version'] for m in report['model_versions']]}; "
            f"LOAD settling {settling_text(s['before'])} -> {settling_text(s['after'])}; "
            "after the redesign "
            f"flagged {', '.join(report['after_redesign_flagged']) or 'nothing'}\n"
        )
    ok = report["approved"] and not report["after_redesign_flagged"]
    return 0 if ok else 1


def add_demo_command(subparsers: Any) -> None:
    """``mpm demo``."""
    p = subparsers.add_parser(
        "demo",
        help="the live service end to end: mpm sim + mpm monitor over Zenoh, approve, redesign",
        description=(
            "Start mpm sim SCENARIO (--speed max) and mpm monitor --auto-approve as separate "
            "processes over Zenoh on loopback, show the excitation, detection, proposal, "
            "approval and redesign on stderr, and the LOAD settling before and after. A "
            "scenario with nothing to detect, or not excited, ends as soon as the monitor has "
            "analysed what the simulator holds, saying which; a proposal the gate or the "
            "controller refuses ends the run with the reason. Exit 1 if nothing was approved "
            "(also then, and when a child fails: with --json still one object), or the "
            "analysis after the redesign flags something."
        ),
    )
    p.add_argument("scenario", nargs="?", default="gain-g21", help="scenario (gain-g21)")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.add_argument("--router", action="store_true", help="talk through an mpm router process")
    p.add_argument(
        "--secure",
        action="store_true",
        help="through a secured router (TEST certificates, passwords, access control); "
        "approved by mpm approve as the approver identity",
    )
    p.add_argument("--rrd", help="Rerun recording of the monitor (default: in the state dir)")
    p.add_argument("--state-dir", help="where runs are kept (default: user data dir/demo)")
    p.add_argument("--config", help="mpm.toml overriding the bundled defaults")
    p.set_defaults(func=_cmd_demo)
