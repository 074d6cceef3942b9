"""``mpm sim``: run a scenario's plant under MPC as a live publisher over Zenoh.

The main CLI adds the subcommand with one call, ``add_sim_command(sub)``. Argument
errors (a bad ``--speed`` or ``--setpoint``) are :class:`~monitor.errors.ConfigError`,
which ``mpm`` maps to exit code 2. The run itself is :class:`sim.publisher.SimPublisher`.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from monitor.cli.zenoh_options import add_zenoh_arguments
from monitor.errors import ConfigError
from monitor.wire.transport import DEFAULT_PLANT

__all__ = ["add_sim_command", "parse_setpoint", "parse_speed", "run_sim_command"]


def parse_speed(text: str) -> float | None:
    """``"max"`` (``None``: as fast as possible) or a positive factor over real time."""
    if text == "max":
        return None
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"--speed: expected a positive number or 'max', got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"--speed: expected a positive number or 'max', got {text!r}")
    return value


def parse_setpoint(text: str) -> tuple[float, dict[str, float]]:
    """``AT_H:CV=VALUE[,CV=VALUE...]`` into ``(at_h, {cv: value})``; values within the
    CV's limits."""
    from sim.model import CV_NAMES, CV_UNITS
    from sim.operating_point import PAPER_OPERATING_POINT as OP

    at, sep, rest = text.partition(":")
    problem = f"--setpoint {text!r}: expected AT_H:CV=VALUE, e.g. 3.0:LOAD=0.45"
    if not sep:
        raise ConfigError(problem)
    try:
        at_h = float(at)
    except ValueError:
        raise ConfigError(problem) from None
    if not (math.isfinite(at_h) and at_h >= 0):
        raise ConfigError(f"--setpoint {text!r}: the time must be >= 0 h")
    values: dict[str, float] = {}
    for part in rest.split(","):
        cv, eq, value = part.partition("=")
        if not eq or cv.strip() not in CV_NAMES:
            raise ConfigError(f"{problem} (CV one of {', '.join(CV_NAMES)})")
        try:
            number = float(value)
        except ValueError:
            raise ConfigError(problem) from None
        i = CV_NAMES.index(cv.strip())
        lo, hi = float(OP.y_min[i]), float(OP.y_max[i])
        if not lo <= number <= hi:  # also refuses nan
            raise ConfigError(
                f"--setpoint {text!r}: {cv.strip()} = {value.strip()} is outside the CV "
                f"limits [{lo:g}, {hi:g}] ({CV_UNITS[cv.strip()]})"
            )
        values[cv.strip()] = number
    return at_h, values


def add_sim_command(
    subparsers: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """Add ``sim`` to ``subparsers``; the parsed namespace's ``func`` runs it."""
    parser = subparsers.add_parser(
        "sim",
        help="run a scenario's plant and MPC live, publishing its streams over Zenoh",
        description=(
            "Step the scenario's (perturbed) plant under an MPC on the original model, one "
            "sample at a time, publishing every MV, CV and set-point on its own key, the "
            "active model (also as a queryable), a bounded history queryable and a liveliness "
            "token; approved models on .../model/approved are checked and applied at a sample "
            'boundary. Prints one JSON line per event on stdout, the first {"event": '
            '"ready"}. Runs until --duration-h or SIGINT/SIGTERM.'
        ),
    )
    parser.add_argument("scenario", help="bundled scenario name or path to a scenario .toml")
    parser.add_argument("--plant", default=DEFAULT_PLANT, help="plant id in the keys (mill)")
    parser.add_argument(
        "--speed",
        default="1",
        help="times faster than real time (1 = 10 s a sample), or 'max' (default 1)",
    )
    parser.add_argument(
        "--duration-h", type=float, help="stop after this much plant time (default: a signal)"
    )
    parser.add_argument(
        "--setpoint",
        action="append",
        default=[],
        metavar="AT_H:CV=VALUE",
        help="an extra set-point move after the scenario's, e.g. 3:LOAD=0.45 (repeatable)",
    )
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument(
        "--history-h",
        type=float,
        default=24.0,
        help="plant hours the history queryable serves (default 24)",
    )
    parser.add_argument(
        "--wait-for-subscribers",
        action="store_true",
        help="hold sample 0 until every signal key has a subscriber",
    )
    parser.add_argument(
        "--linger",
        action="store_true",
        help="after --duration-h, keep answering the model and history queries until a signal",
    )
    parser.add_argument(
        "--state-file",
        help="remember the run here; a restarted sim resumes after the last sample recorded",
    )
    parser.add_argument(
        "--hold-at-h",
        type=float,
        metavar="H",
        help="stop stepping at plant time H until an approved model is applied (demos)",
    )
    parser.add_argument(
        "--row-key",
        action="store_true",
        help="publish each sample as one put on <prefix>/<plant>/rows instead of nine "
        "per-signal puts (faster; a tool subscribing to one signal sees nothing)",
    )
    parser.add_argument("--config", help="mpm.toml with [controller] / [zenoh] overrides")
    add_zenoh_arguments(parser)
    parser.set_defaults(func=run_sim_command)
    return parser


def run_sim_command(args: argparse.Namespace) -> int:
    """Build the live loop from the scenario and configuration and publish until stopped."""
    from monitor.analysis import build_analysis
    from monitor.cli.zenoh_options import settings_from_args
    from monitor.config import load_config
    from monitor.operations.keys import signer_for, trust_for
    from monitor.wire.transport import keys
    from sim.approval_gate import ControllerGate
    from sim.live import LiveLoop
    from sim.publisher import SimOptions, SimPublisher
    from sim.scenario import SetpointChange, load_scenario

    speed = parse_speed(args.speed)
    extra = [SetpointChange(at_h, values) for at_h, values in map(parse_setpoint, args.setpoint)]
    if args.duration_h is not None and not (math.isfinite(args.duration_h) and args.duration_h > 0):
        raise ConfigError(f"--duration-h: expected a positive number, got {args.duration_h}")
    if not (math.isfinite(args.history_h) and args.history_h > 0):
        raise ConfigError(f"--history-h: expected a positive number, got {args.history_h}")
    if args.hold_at_h is not None and not (math.isfinite(args.hold_at_h) and args.hold_at_h > 0):
        raise ConfigError(f"--hold-at-h: expected a positive number, got {args.hold_at_h}")
    if args.seed is not None and args.seed < 0:
        raise ConfigError(f"--seed: expected an integer >= 0, got {args.seed}")
    config = load_config(args.config)
    # The file is shared with the monitor: its [analysis] is checked here too, so a
    # misspelt detector is refused now rather than when a monitor first reads it.
    build_analysis(config.analysis, source=config.source)
    settings = settings_from_args(config.zenoh, args)
    keys(settings.prefix, args.plant)  # refuses a plant id that is not one key chunk
    scenario = load_scenario(args.scenario)
    loop = LiveLoop(
        scenario, config.controller, plant=args.plant, seed=args.seed, extra_setpoints=extra
    )
    options = SimOptions(
        plant=args.plant,
        speed=speed,
        duration_h=args.duration_h,
        history_h=args.history_h,
        wait_for_subscribers=args.wait_for_subscribers,
        linger=args.linger,
        state_file=Path(args.state_file) if args.state_file else None,
        scenario_source=scenario.source,
        hold_at_h=args.hold_at_h,
        row_key=args.row_key,
    )
    gate = ControllerGate(trust_for(settings), max_change_factor=config.max_change_factor)
    signer = signer_for(settings, "controller")
    return SimPublisher(loop, options, settings, gate=gate, signer=signer).run()
