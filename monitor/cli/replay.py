"""``mpm replay SCENARIO``: the daemon's scheduler, analysis and evidence in plant time.

A thin layer over :func:`monitor.replay.replay`: prints each analysis as it happens
(stderr unless ``--quiet``), then each element's evidence verdict over time, the
proposals with their outcomes and the plans; ``--json`` prints one object instead.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from monitor.cli.study import _seed

__all__ = ["add_replay_command", "verdict_spans"]


def verdict_spans(timeline: list[dict[str, Any]]) -> dict[str, list[tuple[float, str]]]:
    """Per element, ``(t_h, verdict)`` each time its evidence verdict changes."""
    out: dict[str, list[tuple[float, str]]] = {}
    for entry in timeline:
        for name, verdict in entry.get("evidence", {}).items():
            spans = out.setdefault(name, [])
            if not spans or spans[-1][1] != verdict:
                spans.append((float(entry["t_h"]), verdict))
    return out


def _cmd_replay(args: argparse.Namespace) -> int:
    from monitor.config import load_config
    from monitor.output import dumps
    from monitor.replay import replay
    from sim.scenario import load_scenario

    config, _ = load_config(args.config).with_plugins(args.detector, args.updater)
    scenario = load_scenario(args.scenario)
    quiet = args.quiet or args.json
    result = replay(
        scenario,
        config,
        seed=args.seed,
        approve=args.approve,
        plans=args.plans,
        progress=None if quiet else lambda line: print(line, file=sys.stderr, flush=True),
    )
    if args.json:
        print(dumps(result.as_dict()))
        return 0
    print(
        f"replay of {scenario.name} ({result.duration_h:g} h, seed {result.seed}): "
        f"{result.checks} checks, {len(result.timeline)} analyses, {result.wall_s:.1f} s"
    )
    for name, spans in verdict_spans(result.timeline).items():
        print(f"  {name}: " + ", ".join(f"{v} from {t:.2f} h" for t, v in spans))
    for p in result.proposals:
        print(
            f"proposal {p['id']} at {p['t_h']:.2f} h on v{p['base_version']}: "
            f"{', '.join(p['elements'])}; {p['outcome']}"
        )
    for e in result.events:
        print(f"{e['event']} at {e['t_h']:.2f} h: {', '.join(e['elements'])}")
    print(f"plans: {len(result.plans)}")
    print(f"proposed: {', '.join(result.proposed) or 'nothing'}")
    return 0


def add_replay_command(sub: Any) -> None:
    p = sub.add_parser(
        "replay",
        help="the daemon's logic over a scenario in plant time, no Zenoh",
        description="Run SCENARIO's plant under MPC through the daemon's scheduler, "
        "analysis, evidence across windows and proposals in plant time, approving "
        "proposals per --approve, and print the timeline.",
    )
    p.add_argument("scenario", help="bundled scenario name or scenario file")
    p.add_argument("--config", help="mpm.toml to use (default: the packaged defaults)")
    p.add_argument("--seed", type=_seed, help="noise seed (default: the scenario's)")
    p.add_argument("--detector", help="detector plugin (default: the config's)")
    p.add_argument("--updater", help="updater plugin (default: the config's)")
    p.add_argument(
        "--approve",
        choices=("all", "first", "none"),
        default="all",
        help="which proposals are approved and applied (default: all)",
    )
    p.add_argument(
        "--no-plans",
        dest="plans",
        action="store_false",
        help="propose no excitation plans (default: the built-in planner, approved per --approve)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.set_defaults(func=_cmd_replay)
