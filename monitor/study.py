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
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from monitor.analysis import Analysis, DetectionOutcome, UpdateOutcome, build_analysis
from monitor.config import Config
from monitor.errors import ConfigError
from monitor.metrics import bounds_summary, load_settling_h, mv_excursion
from monitor.report import REPORT_SCHEMA_VERSION, validate_report
from monitor.window import Window
from sim.closed_loop import Trajectory, run_closed_loop, sample_times, step_test
from sim.model import CV_NAMES, Element, ModelMatrix, paper_model
from sim.mpc import MPC
from sim.operating_point import PAPER_OPERATING_POINT, OperatingPoint
from sim.plant_spec import build_plant, circuit_step_test, truth_model
from sim.plant_spec import controller_model as scenario_controller_model
from sim.scenario import Scenario, check_delays

__all__ = [
    "RUN_NAMES",
    "STUDY_STAGES",
    "RunRecord",
    "StudyResult",
    "run_streams",
    "run_study",
    "simulate_run",
]

RUN_NAMES = ("nominal", "mismatch", "updated")
STUDY_STAGES = 3 * len(RUN_NAMES) + 1
"""Stages reported to ``run_study``'s ``progress``: three per run, and the update."""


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
    changed: bool = True,
) -> Trajectory:
    """One closed-loop detection run of ``scenario.duration_h`` with explicit randomness.

    On the circuit plant, ``changed`` says whether the scenario's parameter changes
    happen (the nominal run has none).
    """
    t_h = sample_times(scenario.duration_h, controller_model.sample_time_h)
    noise = rng.normal(size=(len(t_h), 3)) * scenario.noise_std(noise_scale)
    disturbance = scenario.disturbance_signal(t_h, rng, noise_scale)
    plant = build_plant(scenario.plant, plant_model, op, noise, disturbance, changed=changed)
    controller = MPC(controller_model, config.controller, op)
    trajectory = run_closed_loop(plant, controller, scenario.setpoint_schedule(op.y0, t_h), t_h)
    check_finite(trajectory, scenario.source)
    return trajectory


DIVERGED = 1e6
"""A CV this many ranges away from its limits means the closed loop diverged."""


def check_finite(trajectory: Trajectory, source: str) -> None:
    """Raise :class:`ConfigError` naming ``source`` if the closed loop blew up."""
    y = trajectory.y_true
    op = PAPER_OPERATING_POINT
    scale = DIVERGED * (op.y_max - op.y_min)
    bad = ~np.isfinite(y) | (np.abs(y - op.y0) > scale)
    if np.any(bad) or not np.all(np.isfinite(trajectory.u)):
        n, i = np.argwhere(bad)[0] if np.any(bad) else (0, 0)
        raise ConfigError(
            f"{source}: mismatch: the closed loop diverged ({CV_NAMES[i]} = {y[n, i]:.3g} at "
            f"{trajectory.t_h[n]:.2f} h); the plant is too far from the model for this controller"
        )


def run_study(
    scenario: Scenario,
    config: Config,
    *,
    seed: int | None = None,
    noise_scale: float = 1.0,
    op: OperatingPoint = PAPER_OPERATING_POINT,
    analysis: Analysis | None = None,
    progress: Callable[[str], None] | None = None,
) -> StudyResult:
    """Run the three runs of ``scenario`` and build the report (README "Report format").

    ``progress``, if given, is called with a short description after each of the
    :data:`STUDY_STAGES` stages (closed loop, detection, step test per run; update).
    """
    t_start = time.perf_counter()
    seed = scenario.seed if seed is None else seed
    check_delays(
        scenario,
        config.controller.prediction_horizon,
        f"{config.source}: controller.prediction_horizon",
    )
    analysis = analysis or build_analysis(config.analysis, source=config.source)
    tell = progress or (lambda _stage: None)
    spec = scenario.plant
    model = scenario_controller_model(spec, paper_model())
    plant = (
        truth_model(spec, scenario.duration_h) if spec.is_circuit else scenario.plant_model(model)
    )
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
            changed=name != "nominal",
        )
        tell(f"{name} run: closed loop")
        window = Window.from_trajectory(trajectory, controller_model, op)
        detection = analysis.detect(window)
        tell(f"{name} run: detection")
        if spec.is_circuit:
            at_h = None if name == "nominal" else scenario.duration_h
            step = circuit_step_test(
                spec, controller_model, config.controller, op, changes_at_h=at_h
            )
        else:
            step = step_test(plant_model, controller_model, config.controller, op)
        check_finite(step, scenario.source)
        tell(f"{name} run: step test")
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
            tell("update")
            if update is not None:
                runs[name]["update"] = update.as_dict()

    truth = scenario.mismatched_elements
    if spec.is_circuit:  # the elements material in the circuit's local model after the change
        from sim.circuit_truth import scenario_truth

        truth = list(scenario_truth(scenario, config.controller).material)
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
            "mismatched": list(truth),
            "elements": {n: plant[n].as_dict() for n in truth},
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
