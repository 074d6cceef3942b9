"""``mpm study``: the paper's three runs of one scenario, offline and faster than real time.

1. ``nominal``: plant = model, with the scenario's noise, set-points, disturbances;
   detection;
2. ``mismatch``: the perturbed plant under the original model; detection, then the
   updater on the flagged elements;
3. ``updated``: the perturbed plant under the updated model; detection (absent when
   no update was made).

Each run also gets a noise-free, disturbance-free closed-loop LOAD step test with
that run's plant and model, which gives ``load_settling_h`` and ``mv_excursion``.
Detection runs on each run's whole window (the paper's 5 h); the plugins see the
window and its model only, never the scenario or its truth.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from monitor.analysis import Analysis, DetectionOutcome, UpdateOutcome, build_analysis
from monitor.config import Config
from monitor.metrics import bounds_summary, load_settling_h, mv_excursion
from monitor.report import REPORT_SCHEMA_VERSION, validate_report
from monitor.window import Window
from sim.closed_loop import Trajectory, run_closed_loop, sample_times, step_test
from sim.model import Element, ModelMatrix, paper_model
from sim.mpc import MPC
from sim.operating_point import PAPER_OPERATING_POINT, OperatingPoint
from sim.plant import LinearPlant
from sim.scenario import Scenario

__all__ = ["RUN_NAMES", "RunRecord", "StudyResult", "run_streams", "run_study", "simulate_run"]

RUN_NAMES = ("nominal", "mismatch", "updated")


@dataclass(frozen=True)
class RunRecord:
    """One run of a study: its closed loop, its window, its step test and its models."""

    name: str
    plant_model: ModelMatrix
    controller_model: ModelMatrix
    trajectory: Trajectory
    step: Trajectory
    window: Window
    detection: DetectionOutcome


@dataclass(frozen=True)
class StudyResult:
    """The report (JSON-ready, schema-valid) and the records behind it."""

    report: dict[str, Any]
    runs: dict[str, RunRecord]
    update: UpdateOutcome | None


def run_streams(seed: int) -> list[np.random.Generator]:
    """One independent generator per run (nominal, mismatch, updated) from the seed."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(RUN_NAMES))]


def simulate_run(
    scenario: Scenario,
    plant_model: ModelMatrix,
    controller_model: ModelMatrix,
    config: Config,
    rng: np.random.Generator,
    *,
    noise_scale: float = 1.0,
    op: OperatingPoint = PAPER_OPERATING_POINT,
) -> Trajectory:
    """One closed-loop detection run of ``scenario.duration_h`` with explicit randomness."""
    t_h = sample_times(scenario.duration_h, controller_model.sample_time_h)
    noise = rng.normal(size=(len(t_h), 3)) * scenario.noise_std(noise_scale)
    disturbance = scenario.disturbance_signal(t_h, rng, noise_scale)
    plant = LinearPlant(plant_model, op, noise, disturbance)
    controller = MPC(controller_model, config.controller, op)
    return run_closed_loop(plant, controller, scenario.setpoint_schedule(op.y0, t_h), t_h)


def run_study(
    scenario: Scenario,
    config: Config,
    *,
    seed: int | None = None,
    noise_scale: float = 1.0,
    op: OperatingPoint = PAPER_OPERATING_POINT,
    analysis: Analysis | None = None,
) -> StudyResult:
    """Run the three runs of ``scenario`` and build the report (SPEC section 5)."""
    t_start = time.perf_counter()
    seed = scenario.seed if seed is None else seed
    analysis = analysis or build_analysis(config.analysis, source=config.source)
    model = paper_model()
    plant = scenario.plant_model(model)
    streams = run_streams(seed)

    records: dict[str, RunRecord] = {}
    runs: dict[str, dict[str, Any]] = {}
    update: UpdateOutcome | None = None
    plan: list[tuple[str, ModelMatrix, ModelMatrix]] = [
        ("nominal", model, model),
        ("mismatch", plant, model),
    ]
    for index in range(len(RUN_NAMES)):
        if index == 2:
            if update is None or update.result is None or not update.result.elements:
                break
            proposal = {n: Element(e.k, e.a, e.th) for n, e in update.result.elements.items()}
            plan.append(("updated", plant, model.with_elements(proposal)))
        name, plant_model, controller_model = plan[index]
        trajectory = simulate_run(
            scenario,
            plant_model,
            controller_model,
            config,
            streams[index],
            noise_scale=noise_scale,
            op=op,
        )
        window = Window.from_trajectory(trajectory, controller_model, op)
        detection = analysis.detect(window)
        step = step_test(plant_model, controller_model, config.controller, op)
        records[name] = RunRecord(
            name, plant_model, controller_model, trajectory, step, window, detection
        )
        runs[name] = {
            "detection": detection.as_dict(),
            "load_settling_h": load_settling_h(step),
            "mv_excursion": mv_excursion(step),
            "closed_loop": bounds_summary(trajectory, op),
            "step_test": bounds_summary(step, op),
            "model_version": controller_model.version,
        }
        if name == "mismatch":
            update = analysis.update(window, detection)
            if update is not None:
                runs[name]["update"] = update.as_dict()

    solve_ms = 1e3 * np.concatenate(
        [np.concatenate([r.trajectory.solve_s, r.step.solve_s]) for r in records.values()]
    )
    timing: dict[str, float] = {
        "wall_s": 0.0,
        "mpc_step_ms_median": float(np.median(solve_ms)),
        "mpc_step_ms_p95": float(np.percentile(solve_ms, 95)),
        "detection_s": records["mismatch"].detection.seconds,
    }
    if update is not None:
        timing["update_s"] = update.seconds
    report: dict[str, Any] = {
        "schema": REPORT_SCHEMA_VERSION,
        "scenario": scenario.name,
        "description": scenario.description,
        "seed": seed,
        "noise_scale": noise_scale,
        "truth": {
            "mismatched": scenario.mismatched_elements,
            "elements": {n: plant[n].as_dict() for n in scenario.mismatched_elements},
        },
        "analysis": {
            "excitation": analysis.config.excitation,
            "detector": analysis.config.detector,
            "updater": analysis.config.updater,
        },
        "controller": {
            "backend": config.controller.backend,
            "offset": config.controller.offset,
            "config": config.source,
        },
        "runs": runs,
        "timing": timing,
    }
    timing["wall_s"] = time.perf_counter() - t_start
    validate_report(report)
    return StudyResult(report=report, runs=records, update=update)
