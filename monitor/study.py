"""``mpm study``: the paper's three runs of one scenario, offline and faster than real time.

1. ``nominal``: plant = model, with the scenario's noise, set-points, disturbances;
2. ``mismatch``: the perturbed plant under the original model; then the update;
3. ``updated``: the perturbed plant under the updated model (absent without update).

Each run also gets a noise-free, disturbance-free closed-loop LOAD step test with
that run's plant and model, which gives ``load_settling_h`` and ``mv_excursion``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from monitor.config import Config
from monitor.metrics import bounds_summary, load_settling_h, mv_excursion
from monitor.report import REPORT_SCHEMA_VERSION, validate_report
from sim.closed_loop import Trajectory, run_closed_loop, sample_times, step_test
from sim.model import ModelMatrix, paper_model
from sim.mpc import MPC
from sim.operating_point import PAPER_OPERATING_POINT, OperatingPoint
from sim.plant import LinearPlant
from sim.scenario import Scenario

__all__ = ["RunRecord", "StudyResult", "run_study"]

RUN_NAMES = ("nominal", "mismatch", "updated")


@dataclass(frozen=True)
class RunRecord:
    """One run of a study: its closed loop, its step test and the models involved."""

    name: str
    plant_model: ModelMatrix
    controller_model: ModelMatrix
    trajectory: Trajectory
    step: Trajectory


@dataclass(frozen=True)
class StudyResult:
    """The report (JSON-ready, schema-valid) and the records behind it."""

    report: dict[str, Any]
    runs: dict[str, RunRecord]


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


def _oracle_update(scenario: Scenario, model: ModelMatrix, truth: ModelMatrix) -> dict[str, Any]:
    """Placeholder updater: the true parameters of the mismatched elements."""
    elements = {
        name: {
            **truth[name].as_dict(),
            "se": {"k": 0.0, "a": 0.0, "th": 0.0},
            "before": model[name].as_dict(),
        }
        for name in scenario.mismatched_elements
    }
    return {"updater": "oracle", "elements": elements}


def run_study(
    scenario: Scenario,
    config: Config,
    *,
    seed: int | None = None,
    noise_scale: float = 1.0,
    op: OperatingPoint = PAPER_OPERATING_POINT,
) -> StudyResult:
    """Run the three runs of ``scenario`` and build the report (SPEC section 5)."""
    t_start = time.perf_counter()
    seed = scenario.seed if seed is None else seed
    model = paper_model()
    plant = scenario.plant_model(model)
    # One independent stream per run, all derived from the study's seed.
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(RUN_NAMES))]

    records: dict[str, RunRecord] = {}
    runs: dict[str, dict[str, Any]] = {}
    update: dict[str, Any] | None = None
    plan: list[tuple[str, ModelMatrix, ModelMatrix]] = [
        ("nominal", model, model),
        ("mismatch", plant, model),
    ]
    for index in range(len(RUN_NAMES)):
        if index == 2:
            if update is None or not update["elements"]:
                break
            updated = model.with_elements(
                {
                    name: type(model[name])(k=e["k"], a=e["a"], th=e["th"])
                    for name, e in update["elements"].items()
                }
            )
            plan.append(("updated", plant, updated))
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
        step = step_test(plant_model, controller_model, config.controller, op)
        records[name] = RunRecord(name, plant_model, controller_model, trajectory, step)
        runs[name] = {
            "load_settling_h": load_settling_h(step),
            "mv_excursion": mv_excursion(step),
            "closed_loop": bounds_summary(trajectory, op),
            "step_test": bounds_summary(step, op),
            "model_version": controller_model.version,
        }
        if name == "mismatch":
            update = _oracle_update(scenario, model, plant)
            runs[name]["update"] = update

    solve_ms = (
        np.concatenate(
            [np.concatenate([r.trajectory.solve_s, r.step.solve_s]) for r in records.values()]
        )
        * 1e3
    )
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
        "controller": {
            "backend": config.controller.backend,
            "offset": config.controller.offset,
            "config": config.source,
        },
        "runs": runs,
        "timing": {
            "wall_s": time.perf_counter() - t_start,
            "mpc_step_ms_median": float(np.median(solve_ms)),
            "mpc_step_ms_p95": float(np.percentile(solve_ms, 95)),
        },
    }
    validate_report(report)
    return StudyResult(report=report, runs=records)
