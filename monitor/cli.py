"""The ``mpm`` command line. The only place that prints results or picks exit codes."""

from __future__ import annotations

import argparse
import math
import os
import sys
import traceback
from collections.abc import Sequence
from dataclasses import replace
from typing import NoReturn, cast

from monitor import __version__
from monitor.compare_cli import add_compare_command
from monitor.deploy_cli import add_certs_command, add_router_command, add_router_config_command
from monitor.errors import MpmError
from monitor.identify_cli import add_parser as add_identify_command
from monitor.plugins_cli import add_plugins_command
from monitor.review.options import add_review_arguments, review_sinks, review_study
from monitor.service.commands import add_monitor_command
from monitor.service.demo_cli import add_demo_command
from monitor.service.gate_commands import add_gate_command
from monitor.sim_cli import add_sim_command
from monitor.threads import limit_threads
from sim import limits

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (``mpm study: error: ...``), exit 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= limits.MAX_SEED:
        raise argparse.ArgumentTypeError(f"expected an integer in [0, 2**63 - 1], got {text!r}")
    return value


def _noise_scale(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0.0 <= value <= limits.MAX_NOISE_SCALE):
        raise argparse.ArgumentTypeError(
            f"expected a finite number in [0, {limits.MAX_NOISE_SCALE:g}], got {text!r}"
        )
    return value


def _steps(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not MIN_BENCH_STEPS <= value <= MAX_BENCH_STEPS:
        raise argparse.ArgumentTypeError(
            f"expected an integer in [{MIN_BENCH_STEPS}, {MAX_BENCH_STEPS}] (at least "
            f"{MIN_BENCH_STEPS} for a meaningful p95), got {text!r}"
        )
    return value


MIN_BENCH_STEPS = 500
MAX_BENCH_STEPS = 100_000


def _cmd_study(args: argparse.Namespace) -> int:
    from monitor.analysis import build_analysis
    from monitor.config import load_config
    from monitor.output import check_output_path, dumps, write_text
    from monitor.progress import Progress
    from monitor.study import STUDY_STAGES, run_study
    from monitor.summary import study_summary
    from sim.scenario import load_scenario

    if args.out:
        check_output_path(args.out)
    config = load_config(args.config)
    overrides = {k: v for k, v in (("detector", args.detector), ("updater", args.updater)) if v}
    if overrides:
        config = replace(config, analysis=replace(config.analysis, **overrides))
    scenario = load_scenario(args.scenario)
    review = review_sinks(args)

    analysis = build_analysis(
        config.analysis,
        source=config.source,
        where={k: f"--{k}" for k in overrides},
    )
    with Progress(f"mpm study {scenario.name}", STUDY_STAGES, enabled=not args.quiet) as bar:
        result = run_study(
            scenario,
            config,
            seed=args.seed,
            noise_scale=args.noise_scale,
            analysis=analysis,
            progress=bar,
        )
    finish_review = review_study(review, result)
    text = dumps(result.report)
    if args.out:
        write_text(args.out, text + "\n")
    if args.json:
        print(text)
        finish_review()
        return 0
    print(study_summary(result.report))
    if args.out:
        print(f"report written to {args.out}")
    finish_review()
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from monitor.bench import run_bench
    from monitor.config import load_config
    from monitor.output import dumps
    from monitor.progress import Progress

    config = load_config(args.config)
    if args.live_only:
        from monitor.service.live_bench import LIVE_STAGES, live_bench, live_lines

        with Progress("mpm bench --live-only", LIVE_STAGES, enabled=not args.quiet) as bar:
            result = live_bench(config, quick=args.quick, progress=bar)
        print(dumps(result) if args.json else "\n".join(live_lines(result)))
        return 0
    with Progress("mpm bench", BENCH_STAGES, enabled=not args.quiet) as bar:
        repeats = {"study_repeats": 1, "analysis_repeats": 1} if args.quick else {}
        result = run_bench(config, steps=args.steps, progress=bar, **repeats)
    if args.json:
        print(dumps(result))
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
    print(
        f"circuit under the MPC, 5 plant-hours: median wall {result['circuit_5h_wall_s']:.2f} s "
        f"(plant {result['circuit_plant_ms_per_sample']:.3f} ms per sample; the MPC's design "
        f"from the identified model {result['circuit_mpc_build_s']:.2f} s once)"
    )
    print(
        f"mpm sim --speed max to one subscriber (loopback, another process): median "
        f"{result['sim_publish_samples_per_s']:.0f} samples/s "
        f"({result['sim_publish_values_per_s']:.0f} values/s)"
    )
    print(
        f"mpm study gain-g21 --rrd: median wall {result['study_rrd_wall_s']:.2f} s; "
        f"Rerun logging {result['review_logging_s']:.3f} s "
        f"(+{100 * result['review_overhead']:.1f}% of the study)"
    )
    m = result["monitor"]
    print(
        f"mpm monitor: ingest {m['ingest_samples_per_s']:.0f} values/s over loopback; "
        f"latency p50 {m['latency_ms_p50']:.2f} ms, p99 {m['latency_ms_p99']:.1f} ms at "
        f"{m['latency_rate_values_per_s']:.0f} values/s while analysing "
        f"({m['analyses_during_latency_run']} analyses, median {m['analysis_s_median']:.2f} s); "
        f"{m['plants_served']} plants per process (limit: {m['plants_served_limit']}); "
        f"{m['rss_mb_per_plant']:.2f} MB per plant"
    )
    print(
        f"mpm monitor --rrd: ingest {m['ingest_samples_per_s_with_rrd']:.0f} values/s "
        f"({100 * m['ingest_rrd_ratio']:.0f}% of the rate without the recording)"
    )
    print(f"BLAS threads: {result['blas_threads']}")
    return 0


BENCH_STAGES = 6


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from sim.scenario import bundled_scenarios, load_scenario

    for name in bundled_scenarios():
        print(f"{name:20s} {load_scenario(name).description}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mpm", description="model-plant mismatch monitor for MPC")
    parser.add_argument("--version", action="version", version=f"mpm-monitor {__version__}")
    # Subparsers are _Parser too (one-line errors); typed as the plain parser they extend.
    sub = cast(
        "argparse._SubParsersAction[argparse.ArgumentParser]",
        parser.add_subparsers(dest="command", required=True),
    )

    study = sub.add_parser(
        "study", help="run a scenario's nominal / mismatch / updated runs offline"
    )
    study.add_argument("scenario", help="bundled scenario name or path to a scenario .toml")
    study.add_argument("--config", help="mpm.toml with [controller] / [analysis] overrides")
    study.add_argument("--seed", type=_seed, help="override the scenario's seed (>= 0)")
    study.add_argument(
        "--noise-scale",
        type=_noise_scale,
        default=1.0,
        help=f"multiply noise and disturbances (0 ... {limits.MAX_NOISE_SCALE:g})",
    )
    study.add_argument("--detector", help="detector plugin (overrides [analysis] detector)")
    study.add_argument("--updater", help="updater plugin (overrides [analysis] updater)")
    study.add_argument(
        "--out", help="write the JSON report to this file (the summary still goes to stdout)"
    )
    study.add_argument(
        "--json", action="store_true", help="print the JSON report on stdout instead of a summary"
    )
    study.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    add_review_arguments(study)
    study.set_defaults(func=_cmd_study)

    bench = sub.add_parser("bench", help="benchmark the MPC step and a whole study (medians)")
    bench.add_argument("--config", help="mpm.toml with overrides")
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.add_argument(
        "--steps",
        type=_steps,
        default=600,
        help=f"MPC steps timed after warm-up ({MIN_BENCH_STEPS} ... {MAX_BENCH_STEPS})",
    )
    bench.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    bench.add_argument(
        "--live-only",
        action="store_true",
        help="only the live-service figures, with the multi-plant and scaled-time runs",
    )
    bench.add_argument(
        "--quick",
        action="store_true",
        help="each figure measured once (with --live-only: tiny runs); a check, not figures",
    )
    bench.set_defaults(func=_cmd_bench)

    scen = sub.add_parser("scenarios", help="list the bundled scenarios")
    scen.set_defaults(func=_cmd_scenarios)
    add_plugins_command(sub)
    add_compare_command(sub)
    add_monitor_command(sub)
    add_gate_command(sub)
    add_demo_command(sub)
    add_sim_command(sub)
    add_identify_command(sub)
    add_router_command(sub)
    add_router_config_command(sub)
    add_certs_command(sub)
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
    except KeyboardInterrupt:
        print("mpm: interrupted", file=sys.stderr)
        return 130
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
