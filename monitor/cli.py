"""The ``mpm`` command line. The only place that prints results or picks exit codes."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from monitor import __version__
from monitor.compare import add_compare_command
from monitor.errors import MpmError
from monitor.plugins_cli import add_plugins_command

__all__ = ["main"]


def _fmt_h(value: float | None) -> str:
    return "not settled (> 9 h)" if value is None else f"{value:.2f} h"


def _study_summary(report: dict[str, Any]) -> str:
    lines = [
        f"scenario {report['scenario']} (seed {report['seed']}): "
        f"truth {report['truth']['mismatched']}"
    ]
    for name, run in report["runs"].items():
        exc = ", ".join(f"{k} {v:.1f}" for k, v in run["mv_excursion"].items())
        lines.append(
            f"  {name:9s} LOAD settling {_fmt_h(run['load_settling_h'])}; MV excursion {exc}"
        )
        det = run["detection"]
        if "error" in det:
            lines.append(f"            detector {det['detector']} failed: {det['error']}")
        else:
            ok = "ok" if det["excitation"]["ok"] else "INSUFFICIENT"
            flagged = ", ".join(det["flagged"]) or "nothing"
            lines.append(f"            excitation {ok}; {det['detector']} flags {flagged}")
        if "update" in run:
            upd = run["update"]
            for el, p in upd["elements"].items():
                lines.append(
                    f"            update ({upd['updater']}) {el}: "
                    f"k={p['k']:.6g} a={p['a']:.6g} th={p['th']:.6g}"
                )
    t = report["timing"]
    lines.append(f"  wall {t['wall_s']:.2f} s; MPC step median {t['mpc_step_ms_median']:.3f} ms")
    return "\n".join(lines)


def _cmd_study(args: argparse.Namespace) -> int:
    from monitor.config import load_config
    from monitor.study import run_study
    from sim.scenario import load_scenario

    config = load_config(args.config)
    overrides = {k: v for k, v in (("detector", args.detector), ("updater", args.updater)) if v}
    if overrides:
        config = replace(config, analysis=replace(config.analysis, **overrides))
    scenario = load_scenario(args.scenario)
    if args.noise_scale < 0:
        raise MpmError(f"--noise-scale must be >= 0, got {args.noise_scale}")
    result = run_study(scenario, config, seed=args.seed, noise_scale=args.noise_scale)
    text = json.dumps(result.report, indent=2)
    if args.out:
        Path(args.out).write_text(text + "\n")
        print(_study_summary(result.report), file=sys.stderr)
        print(f"report written to {args.out}", file=sys.stderr)
    else:
        print(text)
        print(_study_summary(result.report), file=sys.stderr)
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from monitor.bench import run_bench
    from monitor.config import load_config

    if args.steps < 500:
        raise MpmError(f"--steps must be >= 500 for a meaningful p95, got {args.steps}")
    result = run_bench(load_config(args.config), steps=args.steps)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    q = result["qp"]
    print(
        f"QP: {q['variables']} variables, {q['constraints']} constraints "
        f"({q['mv_rows']} MV rows, 2 x {q['cv_rows_per_side']} CV rows over "
        f"{q['constrained_prediction_steps']} "
        f"of {q['prediction_horizon']} prediction steps, {q['slack_bounds']} slack bounds)"
    )
    for name, b in result["backends"].items():
        qp_ms = b["qp_step_ms_median"]
        print(
            f"MPC step [{name}]: median {b['mpc_step_ms_median']:.3f} ms, "
            f"p95 {b['mpc_step_ms_p95']:.3f} ms, "
            f"QP needed in {100 * b['qp_solved_fraction']:.0f}% of steps"
            + (f" (median {qp_ms:.3f} ms then)" if qp_ms is not None else "")
        )
    for name, secs in result["detection_s_by_detector"].items():
        print(f"detection [{name}] on a 5 h window: median {secs * 1e3:.0f} ms")
    for name, by_scen in result["update_s_by_scenario"].items():
        figures = ", ".join(f"{scen} {secs * 1e3:.0f} ms" for scen, secs in by_scen.items())
        print(f"update [{name}]: median {figures}")
    print(
        f"mpm study gain-g21: median wall {result['study_wall_s']:.2f} s "
        f"over {result['study_repeats']} runs"
    )
    return 0


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from sim.scenario import bundled_scenarios, load_scenario

    for name in bundled_scenarios():
        print(f"{name:20s} {load_scenario(name).description}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mpm", description="model-plant mismatch monitor for MPC")
    parser.add_argument("--version", action="version", version=f"mpm-monitor {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    study = sub.add_parser(
        "study", help="run a scenario's nominal / mismatch / updated runs offline"
    )
    study.add_argument("scenario", help="bundled scenario name or path to a scenario .toml")
    study.add_argument("--config", help="mpm.toml with [controller] / [analysis] overrides")
    study.add_argument("--seed", type=int, help="override the scenario's seed")
    study.add_argument(
        "--noise-scale", type=float, default=1.0, help="multiply noise and disturbances"
    )
    study.add_argument("--detector", help="detector plugin (overrides [analysis] detector)")
    study.add_argument("--updater", help="updater plugin (overrides [analysis] updater)")
    study.add_argument("--out", help="write the JSON report here instead of stdout")
    study.set_defaults(func=_cmd_study)

    bench = sub.add_parser("bench", help="benchmark the MPC step and a whole study (medians)")
    bench.add_argument("--config", help="mpm.toml with overrides")
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.add_argument(
        "--steps", type=int, default=600, help="MPC steps timed after warm-up (>= 500)"
    )
    bench.set_defaults(func=_cmd_bench)

    scen = sub.add_parser("scenarios", help="list the bundled scenarios")
    scen.set_defaults(func=_cmd_scenarios)
    add_plugins_command(sub)
    add_compare_command(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code: int = args.func(args)
        return code
    except MpmError as err:
        print(f"mpm: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
