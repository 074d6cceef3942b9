"""The review options every command shares: ``--rrd``, ``--rerun``, ``--rerun-bind``.

``add_review_arguments`` adds them to a subcommand's parser, ``sink_options`` turns
the parsed arguments into :class:`~monitor.review.sinks.SinkOptions`, and
``wait_while_serving`` keeps a served recording alive until Ctrl-C.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from monitor.review.sinks import RERUN_MODES, SinkOptions

if TYPE_CHECKING:
    from monitor.config import Config
    from monitor.review.daemon_sink import RerunSink
    from monitor.study import StudyResult

__all__ = [
    "RERUN_MODES",
    "add_review_arguments",
    "review_compare",
    "review_sink",
    "review_sinks",
    "review_study",
    "sink_options",
    "wait_while_serving",
]


def add_review_arguments(parser: argparse.ArgumentParser, *, per_plant: bool = False) -> None:
    """``--rrd PATH``, ``--rerun serve|spawn``, ``--rerun-bind IP``, ``--rerun-port N``;
    ``per_plant``: the daemon's form, one file per plant and plant-day beside PATH."""
    group = parser.add_argument_group("review in Rerun")
    where = (
        "write Rerun recordings named after this path, one per plant and plant-day: "
        "--rrd live.rrd writes live.PLANT.day0000.rrd, live.PLANT.day0001.rrd, ..."
        if per_plant
        else "write a Rerun recording (.rrd) here"
    )
    group.add_argument("--rrd", type=Path, help=where)
    group.add_argument(
        "--rerun",
        choices=RERUN_MODES,
        help="serve the recording live (loopback) or spawn the native viewer",
    )
    group.add_argument(
        "--rerun-bind", default="127.0.0.1", help="address --rerun serve binds (default loopback)"
    )
    group.add_argument("--rerun-port", type=int, default=9876, help="gRPC port (default 9876)")


def sink_options(args: argparse.Namespace) -> SinkOptions:
    """The sinks the parsed arguments ask for."""
    return SinkOptions(rrd=args.rrd, mode=args.rerun, bind_ip=args.rerun_bind, port=args.rerun_port)


def wait_while_serving(url: str | None, stop: threading.Event | None = None) -> None:
    """Print where to connect and block until Ctrl-C (the server lives with the process)."""
    if url is None:
        return
    sys.stderr.write(
        f"serving the recording at {url} (open with: rerun --connect {url}); Ctrl-C to stop\n"
    )
    sys.stderr.flush()
    with contextlib.suppress(KeyboardInterrupt):
        (stop or threading.Event()).wait()


def review_sinks(args: argparse.Namespace) -> SinkOptions:
    """The sinks asked for, checked before a long run (missing directory, no display)."""
    options = sink_options(args)
    options.check()
    return options


def review_study(options: SinkOptions, result: StudyResult) -> Callable[[], None]:
    """Record ``result`` when asked; returns what the command calls last (serving waits)."""
    if not options.enabled:
        return lambda: None
    from monitor.review.study import record_study

    rec, url = record_study(result, options)
    if options.rrd is not None:
        sys.stderr.write(f"recording written to {options.rrd}\n")
    if options.mode == "serve":

        def serve() -> None:
            wait_while_serving(url)
            rec.disconnect()

        return serve
    rec.disconnect()
    return lambda: None


def review_sink(args: argparse.Namespace, config: Config) -> RerunSink | None:
    """The daemon's Rerun sink for ``mpm monitor --rrd/--rerun``, or None."""
    options = review_sinks(args)
    if not options.enabled:
        return None
    from monitor.review.daemon_sink import RerunSink

    sink = RerunSink(options, config.controller)
    if sink.url is not None:
        sys.stderr.write(f"Rerun live stream at {sink.url} (rerun --connect {sink.url})\n")
    return sink


def review_compare(
    options: SinkOptions,
    scenarios: Sequence[str],
    seeds: Sequence[int],
    detectors: Sequence[str],
) -> tuple[Any, Callable[[], None]]:
    """``mpm compare --rrd``: the per-window callback (or None) and what to call last."""
    if not options.enabled:
        return None, lambda: None
    from monitor.review.compare import CompareRecorder
    from sim.scenario import load_scenario

    loaded = [load_scenario(n) for n in scenarios]
    shown = [
        (sc.name, seeds[0], "mismatch" if sc.mismatched_elements else "nominal") for sc in loaded
    ]
    duration = max(sc.duration_h for sc in loaded)
    recorder = CompareRecorder(options, shown, list(dict.fromkeys(detectors)), duration)

    def finish() -> None:
        rec = recorder.close()
        if options.rrd is not None:
            sys.stderr.write(f"recording written to {options.rrd}\n")
        if options.mode == "serve":
            wait_while_serving(recorder.url)
        rec.disconnect()

    return recorder, finish
