"""``mpm bench``: medians of the timings the README sets targets for.

* The MPC step on the full problem, in closed loop on the noisy ``gain-g21`` plant
  (LOAD's upper bound, equal to its set-point, is active part of the time), for
  each QP back end, after a warm-up; both controllers see the same measurements so
  their moves can be compared.
* Each detector on a 5 h window (``gain-g21``) and each updater on the flagged
  elements of ``gain-g21`` (one gain) and ``g11-multi`` (gain, pole and delay).
* One whole ``mpm study gain-g21``, repeated, median wall time; and the same study
  recorded for Rerun (``--rrd``, into a temporary file), interleaved with the plain
  runs, with the logging time alone and the overhead relative to the plain study.
* ``mpm sim --speed max`` publishing to a subscriber in another process over loopback
  (:mod:`monitor.bench.publisher`).
* the monitor daemon: ingest over loopback, latency while analysing, plants one
  process serves, memory per plant (:mod:`monitor.bench.daemon`); its ingest beside a
  bare Zenoh subscriber's in the same run, per value and on the batched row key
  (:mod:`monitor.bench.ingest_reference`).
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_info

from monitor.bench.daemon import monitor_bench
from monitor.bench.ingest_reference import ingest_reference
from monitor.bench.publisher import sim_publish_rate
from monitor.config import Config
from monitor.plugin_manager import get_plugin_manager
from monitor.study import run_streams, run_study, simulate_run
from monitor.window import Window
from sim.model import paper_model
from sim.mpc import MPC
from sim.operating_point import PAPER_OPERATING_POINT
from sim.plant import LinearPlant
from sim.qp import BACKENDS
from sim.scenario import Scenario, load_scenario

__all__ = ["run_bench"]


def _mpc_closed_loop(config: Config, steps: int, warmup: int, seed: int) -> dict[str, Any]:
    """Drive the plant with the default back end; replay its measurements to the others."""
    op = PAPER_OPERATING_POINT
    scenario = load_scenario("gain-g21")
    model = paper_model()
    plant_model = scenario.plant_model(model)
    T = model.sample_time_h
    t_h = np.arange(steps + warmup) * T
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=(len(t_h), 3)) * scenario.noise_std()
    plant = LinearPlant(plant_model, op, noise, np.zeros_like(noise))
    # Start the bench just before the LOAD step so the bound becomes active in it.
    r = np.tile(op.y0, (len(t_h), 1))
    r[warmup + 60 :, 1] = 0.50

    default = config.controller.backend
    order = [default] + [b for b in BACKENDS if b != default]
    controllers = {b: MPC(model, replace(config.controller, backend=b), op) for b in order}
    times = {b: np.empty(len(t_h)) for b in order}
    solver_used = {b: np.zeros(len(t_h), dtype=bool) for b in order}
    moves = {b: np.empty((len(t_h), 3)) for b in order}
    for n in range(len(t_h)):
        y = plant.measure()
        for b, ctl in controllers.items():
            step = ctl.step(y, r[n])
            times[b][n] = step.solve_s
            solver_used[b][n] = step.used_solver
            moves[b][n] = step.u
        plant.apply(moves[default][n])

    any_ctl = controllers[default]
    backends = {}
    for b in order:
        ms = times[b][warmup:] * 1e3
        backends[b] = {
            "mpc_step_ms_median": float(np.median(ms)),
            "mpc_step_ms_p95": float(np.percentile(ms, 95)),
            "qp_solved_fraction": float(np.mean(solver_used[b][warmup:])),
            "qp_step_ms_median": float(np.median(ms[solver_used[b][warmup:]]))
            if np.any(solver_used[b][warmup:])
            else None,
            "solver_failures": controllers[b].solver_failures,
            "max_abs_move_difference_vs_" + default: float(
                np.max(np.abs(moves[b][warmup:] - moves[default][warmup:]))
            ),
        }
    return {
        "steps_timed": steps,
        "warmup_steps": warmup,
        "backends": backends,
        "qp": {
            "variables": any_ctl.n_variables,
            "constraints": any_ctl.n_constraints,
            "mv_rows": any_ctl.n_mv_rows,
            "cv_rows_per_side": any_ctl.n_cv_rows,
            "slack_bounds": any_ctl.n_cv,
            "constrained_prediction_steps": len(any_ctl.steps),
            "prediction_horizon": any_ctl.settings.prediction_horizon,
        },
    }


def _analysis_timings(config: Config, repeats: int, seed: int) -> dict[str, Any]:
    """Median time of each detector on a 5 h window and of each updater on its flags."""
    model = paper_model()
    host = get_plugin_manager()
    check = host.build_excitation_check(
        config.analysis.excitation,
        config.analysis.options_for("excitation_checks", config.analysis.excitation),
    )
    windows = {}
    for name in ("gain-g21", "g11-multi"):
        scenario = load_scenario(name)
        traj = simulate_run(
            scenario, scenario.plant_model(model), model, config, run_streams(seed)[1]
        )
        windows[name] = (Window.from_trajectory(traj, model, PAPER_OPERATING_POINT), scenario)
    window, _ = windows["gain-g21"]
    detection: dict[str, float] = {}  # each figure includes the excitation check
    for name in sorted(host.detectors):
        detector = host.build_detector(name, config.analysis.options_for("detectors", name))
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            detector.detect(window, check.check(window))
            times.append(time.perf_counter() - t0)
        detection[name] = statistics.median(times)
    update: dict[str, dict[str, float]] = {}
    for name in sorted(host.updaters):
        updater = host.build_updater(name, config.analysis.options_for("updaters", name))
        update[name] = {}
        for scen, (win, scenario) in windows.items():
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                updater.update(win, scenario.mismatched_elements)
                times.append(time.perf_counter() - t0)
            update[name][scen] = statistics.median(times)
    return {"detection_s": detection, "update_s": update}


def _recorded_study(scenario: Scenario, config: Config) -> tuple[float, float]:
    """Wall time of a study recorded to a temporary ``.rrd``, and of its logging alone."""
    from monitor.review.sinks import SinkOptions
    from monitor.review.study import record_study

    previous = os.environ.get("RERUN")
    os.environ["RERUN"] = "on"  # measure the logging even where Rerun is switched off
    try:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            result = run_study(scenario, config)
            t1 = time.perf_counter()
            rec, _ = record_study(result, SinkOptions(rrd=Path(tmp) / "bench.rrd"))
            rec.disconnect()
            t2 = time.perf_counter()
    finally:
        if previous is None:
            del os.environ["RERUN"]
        else:
            os.environ["RERUN"] = previous
    return t2 - t0, t2 - t1


def _circuit_closed_loop(config: Config, repeats: int, seed: int) -> dict[str, float]:
    """5 plant-hours of the circuit under the MPC: circuit-hardness's changed circuit, its
    identified model, noise and LOAD step. The loop is timed (controller and plant
    stepped 1,800 times); the controller's one-off design from the model apart."""
    from sim.closed_loop import run_closed_loop, sample_times
    from sim.plant_spec import build_plant, controller_model

    op = PAPER_OPERATING_POINT
    scenario = load_scenario("circuit-hardness")
    model = controller_model(scenario.plant, paper_model())  # identified once, not timed
    t_h = sample_times(scenario.duration_h, model.sample_time_h)
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=(len(t_h), 3)) * scenario.noise_std()
    r = scenario.setpoint_schedule(op.y0, t_h)
    walls, builds, plant_s = [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        controller = MPC(model, config.controller, op)
        builds.append(time.perf_counter() - t0)
        plant = build_plant(scenario.plant, model, op, noise, np.zeros_like(noise))
        t0 = time.perf_counter()
        traj = run_closed_loop(plant, controller, r, t_h)
        walls.append(time.perf_counter() - t0)
        plant = build_plant(scenario.plant, model, op, noise, np.zeros_like(noise))
        t0 = time.perf_counter()
        for u in traj.u:
            plant.apply(u)
        plant_s.append(time.perf_counter() - t0)
    return {
        "circuit_5h_wall_s": statistics.median(walls),
        "circuit_mpc_build_s": statistics.median(builds),
        "circuit_plant_ms_per_sample": 1e3 * statistics.median(plant_s) / len(t_h),
    }


MONITOR_KEYS = (
    "ingest_samples_per_s",
    "latency_ms_p50",
    "latency_ms_p99",
    "plants_served",
    "rss_mb_per_plant",
)


def run_bench(
    config: Config,
    *,
    steps: int = 600,
    warmup: int = 100,
    study_repeats: int = 3,
    analysis_repeats: int = 5,
    seed: int = 7,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """All benchmark figures as one JSON-ready object.

    ``study_repeats`` and ``analysis_repeats``: how often each whole study, and each
    detection and update, is timed (medians; ``mpm bench --quick`` times each once).

    ``progress`` is called after each of six stages: the MPC steps, detection and
    updates, the whole studies, the simulator's publish rate, the monitor daemon, and
    the end.
    ``blas_threads`` records the BLAS libraries loaded and their thread counts, so a
    figure says what it ran with.
    """
    tell = progress or (lambda _stage: None)
    mpc = _mpc_closed_loop(config, steps, warmup, seed)
    tell(f"MPC step, {steps} steps per back end")
    analysis = _analysis_timings(config, repeats=analysis_repeats, seed=seed)
    tell("detection and updates")
    default = config.controller.backend
    walls, recorded, logging = [], [], []
    scenario = load_scenario("gain-g21")
    for _ in range(study_repeats):
        t0 = time.perf_counter()
        run_study(scenario, config)
        walls.append(time.perf_counter() - t0)
        wall, log_s = _recorded_study(scenario, config)
        recorded.append(wall)
        logging.append(log_s)
    tell(f"{study_repeats} studies, with and without a recording")
    circuit = _circuit_closed_loop(config, study_repeats, seed)
    publish = sim_publish_rate()
    tell("mpm sim publish rate")
    daemon = monitor_bench(config)
    reference = ingest_reference(config, quick=study_repeats == 1)
    tell("mpm monitor ingest, latency, plants, memory")
    limits = threadpool_info()
    blas = sorted({f"{lib['internal_api']} {lib['num_threads']}" for lib in limits})
    tell("done")
    return {
        "blas_threads": ", ".join(blas) or "no BLAS loaded",
        "default_backend": default,
        "mpc_step_ms_median": mpc["backends"][default]["mpc_step_ms_median"],
        "mpc_step_ms_p95": mpc["backends"][default]["mpc_step_ms_p95"],
        "backends": mpc["backends"],
        "qp": mpc["qp"],
        "mpc_steps_timed": mpc["steps_timed"],
        "detection_s": analysis["detection_s"][config.analysis.detector],
        "detection_s_by_detector": analysis["detection_s"],
        "update_s": {n: max(v.values()) for n, v in analysis["update_s"].items()},
        "update_s_by_scenario": analysis["update_s"],
        "study_wall_s": statistics.median(walls),
        "study_repeats": study_repeats,
        **circuit,
        **publish,
        "study_rrd_wall_s": statistics.median(recorded),
        "review_logging_s": statistics.median(logging),
        "review_overhead": statistics.median(logging) / statistics.median(walls),
        "monitor": daemon,
        "ingest_reference": reference,
        **{k: daemon[k] for k in MONITOR_KEYS},
    }
