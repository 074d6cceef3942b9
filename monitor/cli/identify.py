"""``mpm identify [SCENARIO] [--json]``: step tests on the milling circuit and the fit.

The step tests are open loop from the circuit at rest (see :mod:`sim.identify`), with
the scenario's changes in force at the end of its run and its measurement noise
(``--noise-free`` drops it). The table prints each element beside the paper's eq.
15-17; ``--json`` prints the model in the form ``[plant] model = "FILE"`` reads, so
the identified model can be the controller's.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from monitor.errors import ConfigError

__all__ = ["add_parser", "format_table", "run"]


def add_parser(sub: Any) -> None:
    """Register ``identify`` on the ``mpm`` subparsers."""
    p = sub.add_parser("identify", help="step-test the milling circuit and fit the 3x3 model")
    p.add_argument(
        "scenario",
        nargs="?",
        default="circuit-nominal",
        help="a circuit scenario (bundled name or .toml path; default circuit-nominal)",
    )
    p.add_argument("--json", action="store_true", help="print the identified model as JSON")
    p.add_argument("--noise-free", action="store_true", help="step tests without measurement noise")
    p.add_argument(
        "--seed", type=int, help="seed of the measurement noise (default the scenario's)"
    )
    p.set_defaults(func=run)


def format_table(data: dict[str, Any]) -> str:
    """The identified elements beside the paper's, one line per element."""
    lines = [
        f"{'':4s} {'k':>11s} {'+-se':>9s} {'paper':>10s}   {'a 1/h':>8s} {'+-se':>8s} "
        f"{'paper':>7s}   {'th h':>7s} {'+-se':>7s} {'paper':>7s}"
    ]
    for name, e in data["elements"].items():
        p, se = data["paper"][name], e["se"]
        lines.append(
            f"{name:4s} {e['k']:11.4g} {se['k']:9.2g} {p['k']:10.4g}   {e['a']:8.4g} "
            f"{se['a']:8.2g} {p['a']:7.4g}   {e['th']:7.4f} {se['th']:7.2g} {p['th']:7.4f}"
        )
    test = data["test"]
    lines.append(
        f"open-loop step tests of {test['duration_h']:g} h per MV, up and down by "
        + ", ".join(f"{k} {v:g}" for k, v in test["step_sizes"].items())
        + f"; LOAD and SLEV rows fitted over the first {test['integrating_fit_h']:g} h"
        + f"; noise {'none' if test['noise_free'] else 'the scenario' + chr(39) + 's'}"
    )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from sim.circuit_plant import parameters_at
    from sim.identify import identify
    from sim.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    spec = scenario.plant
    if not spec.is_circuit:
        raise ConfigError(f'{scenario.source}: plant.kind: identify needs "circuit"')
    params = parameters_at(spec.circuit(), spec.changes, scenario.duration_h)
    seed = scenario.seed if args.seed is None else args.seed
    noise = None if args.noise_free else scenario.noise_std()
    rng = None if args.noise_free else np.random.default_rng(seed)
    result = identify(params, noise_std=noise, rng=rng)
    data = result.as_dict()
    data["test"]["noise_free"] = bool(args.noise_free)
    data["scenario"] = scenario.name
    if args.json:
        sys.stdout.write(json.dumps(data, indent=2) + "\n")
    else:
        sys.stdout.write(format_table(data) + "\n")
    return 0
