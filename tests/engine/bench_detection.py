"""Time the ``sensitivity`` detector on the benchmark's windows, one checkout per process.

Run as ``python tests/engine/bench_detection.py --repeats 5`` with ``PYTHONPATH`` set to the
checkout to time; ``--compare OLD NEW`` runs both checkouts in turn (A B A B ...) in fresh
processes and prints each one's median per window and the ratio of the medians, for the
detection and for the default updater's update on the window's mismatched elements.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from typing import Any


def _windows(seed: int) -> dict[str, Any]:
    from monitor.config import load_config
    from monitor.study import run_streams, simulate_run
    from monitor.window import Window
    from sim.model import paper_model
    from sim.operating_point import PAPER_OPERATING_POINT
    from sim.scenario import load_scenario

    model, config, out = paper_model(), load_config(), {}
    for name in ("gain-g21", "g11-multi", "tau-g21-g23", "nominal-disturbed"):
        scenario = load_scenario(name)
        plant = scenario.plant_model(model)
        traj = simulate_run(scenario, plant, model, config, run_streams(seed)[1])
        out[name] = (Window.from_trajectory(traj, model, PAPER_OPERATING_POINT), scenario)
    return out


def time_here(repeats: int, seed: int, cpu: bool = False) -> dict[str, float]:
    """Median seconds of one detection (excitation check included) per window, and of
    one update by the default updater on the window's mismatched elements (``update
    NAME``): wall time, or with ``cpu`` the process's CPU time (steadier on a shared
    machine)."""
    clock = time.process_time if cpu else time.perf_counter
    from monitor.config import load_config
    from monitor.plugin_manager import get_plugin_manager

    config, host = load_config(), get_plugin_manager()
    check = host.build_excitation_check("setpoint_energy", {})
    detector = host.build_detector("sensitivity", {})
    name = config.analysis.updater
    updater = host.build_updater(name, config.analysis.options_for("updaters", name))
    result = {}
    windows = _windows(seed)
    first, _ = next(iter(windows.values()))
    detector.detect(first, check.check(first))  # warm-up: imports and caches
    for label, (window, scenario) in windows.items():
        times, updates = [], []
        for _ in range(repeats):
            t0 = clock()
            detector.detect(window, check.check(window))
            t1 = clock()
            if scenario.mismatched_elements:
                updater.update(window, scenario.mismatched_elements)
            updates.append(clock() - t1)
            times.append(t1 - t0)
        result[label] = statistics.median(times)
        if scenario.mismatched_elements:
            result[f"{label} update {name}"] = statistics.median(updates)
    return result


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=101)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--compare", nargs=2, metavar=("OLD", "NEW"))
    parser.add_argument("--cpu", action="store_true", help="CPU time instead of wall time")
    args = parser.parse_args()
    if not args.compare:
        print(json.dumps(time_here(args.repeats, args.seed, args.cpu)))
        return
    runs: dict[str, list[dict[str, float]]] = {p: [] for p in args.compare}
    for _ in range(args.rounds):
        for path in args.compare:
            env = dict(os.environ, PYTHONPATH=path, OMP_NUM_THREADS="1")
            cmd = [sys.executable, __file__, "--repeats", str(args.repeats)]
            cmd += ["--seed", str(args.seed)] + (["--cpu"] if args.cpu else [])
            out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            runs[path].append(json.loads(out.stdout.strip().splitlines()[-1]))
    old, new = args.compare
    for name in runs[old][0]:
        a = statistics.median(r[name] for r in runs[old])
        b = statistics.median(r[name] for r in runs[new])
        print(f"{name:30s} old {a:.4f} s  new {b:.4f} s  ratio {a / b:.2f}")


if __name__ == "__main__":
    main()
