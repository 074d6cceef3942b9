"""``mpm study`` and ``mpm scenarios``: a scenario's offline runs, the bundled scenarios.

A thin layer over :func:`monitor.study.run_study`: parses the flags, prints the summary
or the JSON report and writes the review recording when asked.
"""

from __future__ import annotations

import argparse
import math

from monitor.review.options import add_review_arguments, review_sinks, review_study
from sim import limits

__all__ = ["add_scenarios_command", "add_study_command"]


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
    config, overrides = load_config(args.config).with_plugins(args.detector, args.updater)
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


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from sim.scenario import bundled_scenarios, load_scenario

    for name in bundled_scenarios():
        print(f"{name:20s} {load_scenario(name).description}")
    return 0


def add_study_command(
    sub: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """Add ``study`` to ``sub``; the parsed namespace's ``func`` runs it."""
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
    return study


def add_scenarios_command(
    sub: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """Add ``scenarios`` to ``sub``."""
    scen = sub.add_parser("scenarios", help="list the bundled scenarios")
    scen.set_defaults(func=_cmd_scenarios)
    return scen
