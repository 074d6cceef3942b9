"""The ``mpm compare`` subcommand: argument parsing and output of :mod:`monitor.compare`.

Kept apart from the comparison itself so that adding the subcommand imports nothing
heavy: the simulation, the plugins and the random draws load only when it runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence

from monitor.compare import DEFAULT_DETECTORS, DEFAULT_SEEDS, compare_detectors
from monitor.errors import MpmError
from monitor.review.options import add_review_arguments

__all__ = ["add_compare_command", "parse_seeds", "run_compare_command"]


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"101-105"``, ``"101,103"`` or ``"101-103,110"`` as a tuple of seeds."""
    seeds: list[int] = []
    try:
        for part in filter(None, (p.strip() for p in text.split(","))):
            first, _, last = part.partition("-")
            lo, hi = int(first), int(last or first)
            if lo < 0 or hi < lo:
                raise ValueError(part)
            seeds.extend(range(lo, hi + 1))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"bad seeds {text!r}: expected e.g. 101-105") from err
    if not seeds:
        raise argparse.ArgumentTypeError("no seeds given")
    return tuple(seeds)


def _names(values: Sequence[str]) -> list[str]:
    """``["a,b", "c"]`` -> ``["a", "b", "c"]``: comma- and space-separated lists alike."""
    return [n.strip() for v in values for n in v.split(",") if n.strip()]


def add_compare_command(
    subparsers: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """Add ``compare`` to ``subparsers``; the parsed namespace's ``func`` runs it."""
    parser = subparsers.add_parser(
        "compare",
        help="score several detectors on the same nominal and mismatch runs",
        description=(
            "Simulate the nominal and mismatch runs of each scenario and seed once, run every "
            "detector on the same windows, and count per scenario how often each flagged "
            "exactly the true mismatched elements. Prints a markdown table (or --json)."
        ),
    )
    default = ",".join(DEFAULT_DETECTORS)
    names = f"comma- or space-separated; NAME:key=value for a variant; default: {default}"
    parser.add_argument("--detectors", nargs="+", metavar="NAME", default=[default], help=names)
    parser.add_argument(
        "--scenarios", nargs="+", metavar="NAME", help="default: the bundled scenarios of --plant"
    )
    parser.add_argument("--seeds", type=parse_seeds, default=DEFAULT_SEEDS, help="default: 101-105")
    parser.add_argument("--config", help="mpm.toml with [controller] / [analysis] overrides")
    parser.add_argument(
        "--random",
        type=int,
        metavar="N",
        help="instead of the bundled scenarios, N scenarios drawn at random (each saved)",
    )
    parser.add_argument("--random-seed", type=int, default=None, help="seed of the draws")
    parser.add_argument(
        "--routine",
        action="store_true",
        help="with --random: 24-48 h routine days through the daemon's logic (mpm replay)",
    )
    parser.add_argument(
        "--workers", type=int, default=None, help="processes for the draws (default: cores)"
    )
    parser.add_argument(
        "--plant",
        choices=("linear", "circuit"),
        default="linear",
        help=(
            "the plant: the bundled scenarios compared by default, and with --random "
            "element mismatches (linear) or circuit changes (circuit) drawn"
        ),
    )
    parser.add_argument(
        "--out-dir", default=None, help="where the drawn scenario files go (default: a new dir)"
    )
    out = parser.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true", help="print one JSON object")
    out.add_argument("--markdown", action="store_true", help="print the table (the default)")
    add_review_arguments(parser)
    parser.set_defaults(func=run_compare_command)
    return parser


def run_compare_command(args: argparse.Namespace) -> int:
    """Run the comparison; the table (or JSON) on stdout, progress on stderr. Exit code 0."""
    from monitor.analysis import check_plugin_tables
    from monitor.config import load_config
    from monitor.output import dumps
    from monitor.progress import Progress
    from monitor.review.options import review_compare, review_sinks
    from sim.scenario import bundled_scenarios, load_scenario

    if args.routine and args.random is None:
        raise MpmError("--routine: needs --random N")
    if args.random is not None:
        return _run_random_command(args)
    circuit = args.plant == "circuit"
    scenarios = (
        _names(args.scenarios)
        if args.scenarios
        else [n for n in bundled_scenarios() if load_scenario(n).plant.is_circuit == circuit]
    )
    config = load_config(args.config)
    check_plugin_tables(config.analysis, source=config.source)
    total = len(scenarios) * len(args.seeds)
    detectors = _names(args.detectors)
    record, finish_review = review_compare(review_sinks(args), scenarios, args.seeds, detectors)
    with Progress("mpm compare", total) as bar:
        result = compare_detectors(
            detectors, scenarios, args.seeds, config, progress=bar, on_window=record
        )
    text = dumps(result.as_dict()) if args.json else result.to_markdown()
    sys.stdout.write(text + "\n")
    sys.stderr.write(f"{len(result.records)} detections; wall {result.wall_s:.1f} s\n")
    finish_review()
    return 0


def _run_random_command(args: argparse.Namespace) -> int:
    """``--random N``: draw, save, score (:mod:`monitor.compare_random`)."""
    import tempfile
    from pathlib import Path

    from monitor.compare_random import run_random, to_markdown

    if args.plant == "circuit":
        from monitor.compare_circuit import run_random_circuit as run_random
        from monitor.compare_circuit import to_markdown
    if args.routine:
        return _run_routine_command(args)

    def progress(line: str) -> None:
        sys.stderr.write(line + "\n")

    if args.random < 1:
        raise MpmError("--random: need at least one draw")
    seed = args.random_seed if args.random_seed is not None else time.time_ns() % 2**31
    out_dir = Path(args.out_dir or tempfile.mkdtemp(prefix="mpm-random-"))
    progress(f"random seed {seed}; scenario files in {out_dir}")
    records, summary, meta = run_random(
        args.random, seed, _names(args.detectors), out_dir, config_path=args.config,
        progress=progress,
    )  # fmt: skip
    if args.json:
        data = {"meta": meta, "summary": summary, "records": [r.__dict__ for r in records]}
        text = json.dumps(data, indent=2, default=list, sort_keys=True)
    else:
        text = to_markdown(summary, meta)
    sys.stdout.write(text + "\n")
    progress(f"{meta['draws']} draws; wall {meta['wall_s']:.1f} s")
    return 0


def _progress(line: str) -> None:
    sys.stderr.write(line + "\n")


def _run_routine_command(args: argparse.Namespace) -> int:
    """``--random N --routine``: routine days replayed (:mod:`monitor.compare_routine`)."""
    import tempfile
    from pathlib import Path

    from monitor.compare_routine import record_dict, run_routine, to_markdown

    if args.plant == "circuit":
        raise MpmError("--routine: the linear plant only")
    if args.random < 1:
        raise MpmError("--random: need at least one draw")
    if args.workers is not None and args.workers < 1:
        raise MpmError("--workers: need at least one")
    seed = args.random_seed if args.random_seed is not None else time.time_ns() % 2**31
    out_dir = Path(args.out_dir or tempfile.mkdtemp(prefix="mpm-routine-"))
    sys.stderr.write(f"random seed {seed}; scenario files in {out_dir}\n")
    detectors = _names(args.detectors) if args.detectors != [",".join(DEFAULT_DETECTORS)] else []
    if not detectors:
        from monitor.config import load_config

        detectors = [load_config(args.config).analysis.detector]
    records, summary, meta = run_routine(
        args.random, seed, detectors, out_dir, config_path=args.config, workers=args.workers,
        progress=_progress,
    )  # fmt: skip
    if args.json:
        data = {"meta": meta, "summary": summary, "records": [record_dict(r) for r in records]}
        text = json.dumps(data, indent=2, default=list, sort_keys=True)
    else:
        text = to_markdown(summary, meta)
    sys.stdout.write(text + "\n")
    return 0
