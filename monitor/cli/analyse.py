"""``mpm analyse FILE --model MODEL``: a historian export through the monitor's analysis.

Prints the summary (or the JSON report with ``--json``); a malformed export or model
file ends in one line naming the file, row and column (exit 2).
"""

from __future__ import annotations

import argparse
from typing import Any

from monitor.review.options import add_review_arguments, review_sinks
from sim.operating_point import OperatingPoint

__all__ = ["add_analyse_command"]


def _cmd_analyse(args: argparse.Namespace) -> int:
    from monitor.analysis import build_analysis
    from monitor.config import load_config
    from monitor.historian.analyse import analyse_export, analysis_summary
    from monitor.output import check_output_path, dumps, write_text
    from sim.model_file import read_model_file

    if args.out:
        check_output_path(args.out)
    config, overrides = load_config(args.config).with_plugins(args.detector, args.updater)
    analysis = build_analysis(
        config.analysis, source=config.source, where={k: f"--{k}" for k in overrides}
    )
    review = review_sinks(args)
    model_file = read_model_file(args.model)
    result = analyse_export(args.file, model_file, analysis, max_hold_s=args.max_hold_s)
    if review.rrd is not None or review.mode is not None:
        _record(review, result, model_file.plant or "plant", model_file.operating_point)
    text = dumps(result.report)
    if args.out:
        write_text(args.out, text + "\n")
    print(text if args.json else analysis_summary(result.report))
    return 0


def _record(review: Any, result: Any, plant: str, op: OperatingPoint | None) -> None:
    """The window's samples, residuals and detection in a review recording."""
    from monitor.review.options import wait_while_serving
    from monitor.review.recorder import PlantRecorder

    w = result.window
    assert op is not None
    recorder = PlantRecorder(review, app_id="mpm-analyse", op=op, roll_hours=1e6)
    recorder.samples(plant, w.t_h, w.y, w.u, w.r, op=op)
    recorder.analysis(plant, float(w.t_h[-1]), result.detection, window=w)
    recorder.close()
    wait_while_serving(recorder.url)


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0 < value < 1e6:
        raise argparse.ArgumentTypeError(f"expected seconds > 0, got {text!r}")
    return value


def add_analyse_command(
    sub: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """Add ``analyse`` to ``sub``."""
    p = sub.add_parser("analyse", help="analyse a historian export (CSV or Parquet)")
    p.add_argument("file", help="the export: timestamp column, one column per tag")
    p.add_argument("--model", required=True, help="the controller's model file")
    p.add_argument("--config", help="mpm.toml with [analysis] settings")
    p.add_argument("--detector", help="detector plugin (overrides [analysis] detector)")
    p.add_argument("--updater", help="updater plugin (overrides [analysis] updater)")
    p.add_argument(
        "--max-hold-s",
        type=_positive,
        help="oldest value held onto a grid point, s (default three sample times)",
    )
    p.add_argument("--out", help="write the JSON report to this file")
    p.add_argument("--json", action="store_true", help="print the JSON report")
    add_review_arguments(p)
    p.set_defaults(func=_cmd_analyse)
    return p
