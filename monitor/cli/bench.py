"""``mpm bench``: the benchmark's figures, printed as lines or one JSON object.

A thin layer over :func:`monitor.bench.suite.run_bench` and, with ``--live-only``,
:func:`monitor.bench.live.live_bench`.
"""

from __future__ import annotations

import argparse

__all__ = ["add_bench_command"]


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


def _cmd_bench(args: argparse.Namespace) -> int:
    from monitor.bench.suite import run_bench
    from monitor.config import load_config
    from monitor.output import dumps
    from monitor.progress import Progress

    config = load_config(args.config)
    if args.live_only:
        from monitor.bench.live import LIVE_STAGES, live_bench, live_lines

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


def add_bench_command(
    sub: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """Add ``bench`` to ``sub``; the parsed namespace's ``func`` runs it."""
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
    return bench
