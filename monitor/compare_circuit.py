"""``mpm compare --random N --plant circuit``: detectors on circuit changes drawn at random.

Each draw is a circuit scenario saved as TOML (``mpm study FILE`` reruns it): the
set-points, noise and output disturbances of the linear benchmark's distribution, and
instead of element mismatches, changes of the circuit's ore (:data:`DISTRIBUTION`).
The window scored is the study's ``mismatch`` run (the changed circuit under the
identified model). The truth is :mod:`sim.circuit_truth`'s: the elements whose true
local value degrades the closed-loop step test by more than 20%.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from monitor import compare_random as linear
from monitor.random_draws import draw_scenario, scenario_toml

__all__ = ["DISTRIBUTION", "draw_circuit_scenario", "run_random_circuit"]

KINDS = ("phi_f", "alpha_r", "alpha_f", "phi_r")
FACTOR = (1.05, 1.25)

DISTRIBUTION = f"""\
* the linear benchmark's 5 h runs, set-point moves, measurement noise and output
  disturbances, on the circuit plant under the model identified on the unchanged circuit;
* a third of the draws without a change; the others 1 (70%) or 2 (30%) distinct
  circuit parameters among {", ".join(KINDS)} stepped from the start of the run to
  f x nominal, f = exp(+-U(ln {FACTOR[0]:g}, ln {FACTOR[1]:g})) (x0.80-0.95 or x1.05-1.25);
* truth: the elements whose value in the circuit's local model after the change,
  alone in the plant, raises the noise-free closed-loop LOAD step test's tracking cost
  by more than 20%; a draw whose changes make no element material counts as nominal."""


def draw_circuit_scenario(rng: np.random.Generator, index: int) -> dict[str, Any]:
    """One circuit scenario from :data:`DISTRIBUTION`, as the data of a scenario file."""
    data = draw_scenario(rng, index)
    data.pop("mismatch", None)
    data["description"] = "drawn by mpm compare --random --plant circuit"
    data["plant"] = {"kind": "circuit"}
    if rng.random() >= 1 / 3:
        count = 1 if rng.random() < 0.7 else 2
        changes = []
        for name in rng.choice(KINDS, size=count, replace=False):
            f = float(
                np.exp(rng.uniform(np.log(FACTOR[0]), np.log(FACTOR[1])) * rng.choice([-1, 1]))
            )
            changes.append({"at_h": 0.0, "parameter": str(name), "factor": round(f, 5)})
        data["plant.change"] = changes
    return data


def _run_one(task: tuple[int, str]) -> linear.RandomRecord:
    from monitor.errors import ConfigError, PluginError
    from monitor.study import run_streams, simulate_run
    from monitor.window import Window
    from sim.circuit_truth import circuit_truth
    from sim.model import element_index, paper_model
    from sim.operating_point import PAPER_OPERATING_POINT as OP
    from sim.plant_spec import controller_model, truth_model
    from sim.scenario import load_scenario

    index, path = task
    config = linear._WORKER["config"]
    scenario = load_scenario(path)
    model = controller_model(scenario.plant, paper_model())
    truth = circuit_truth(
        truth_model(scenario.plant, scenario.duration_h), model, config.controller
    )
    material = truth.material
    errors: dict[str, str] = {}
    try:
        traj = simulate_run(scenario, model, model, config, run_streams(scenario.seed)[1])
    except ConfigError as err:  # the closed loop diverged: every detector errs on it
        names = tuple(linear._WORKER["detectors"])
        return linear.RandomRecord(
            index, path, material, dict(truth.degradation), {e: False for e in material},
            {d: () for d in names}, {d: False for d in names}, {d: str(err) for d in names},
        )  # fmt: skip
    window = Window.from_trajectory(traj, model, OP)
    excitation = linear._WORKER["check"].check(window)
    excited = {e: excitation.mv_ok(model.mv_names[element_index(e)[1]]) for e in material}
    flagged, insufficient, seconds, verdicts, reasons = {}, {}, {}, {}, {}
    for name, det in linear._WORKER["detectors"].items():
        t0 = time.perf_counter()
        try:
            result = det.detect(window, excitation)
            flagged[name] = tuple(result.flagged)
            verdicts[name] = {e: result.elements[e].verdict for e in material}
            reasons[name] = {e: linear._reason(result.elements[e]) for e in material}
            insufficient[name] = any(
                v.verdict == "insufficient_excitation" for v in result.elements.values()
            )
        except PluginError as err:
            flagged[name], insufficient[name], errors[name] = (), False, str(err)
        seconds[name] = time.perf_counter() - t0
    return linear.RandomRecord(
        index, path, material, dict(truth.degradation), excited, flagged, insufficient,
        errors, seconds, verdicts, reasons, {e: 0.0 for e in material},
    )  # fmt: skip


def run_random_circuit(
    count: int,
    seed: int,
    detectors: Sequence[str],
    out_dir: Path,
    *,
    config_path: str | None = None,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[list[linear.RandomRecord], dict[str, Any], dict[str, Any]]:
    """Draw ``count`` circuit scenarios from ``seed`` into ``out_dir`` and score them."""
    from monitor.config import load_config
    from sim.scenario import load_scenario

    t0 = time.perf_counter()
    load_config(config_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    tasks = []
    for index in range(count):
        path = out_dir / f"circuit-{index:04d}.toml"
        path.write_text(scenario_toml(draw_circuit_scenario(rng, index)))
        load_scenario(path)
        tasks.append((index, str(path)))
    workers = workers or max(1, os.cpu_count() or 1)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    records: list[linear.RandomRecord] = []
    with ProcessPoolExecutor(
        workers,
        mp_context=get_context("spawn"),
        initializer=linear._init_worker,
        initargs=(tuple(detectors), config_path),
    ) as pool:
        for record in pool.map(_run_one, tasks, chunksize=1):
            records.append(record)
            if progress is not None and (len(records) % 10 == 0 or len(records) == count):
                progress(f"{len(records)}/{count} draws, {time.perf_counter() - t0:.0f} s")
    summary = linear.summarise(records, detectors)
    meta = {
        "plant": "circuit",
        "draws": count,
        "random_seed": seed,
        "nominal": sum(r.nominal for r in records),
        "mismatch": sum(not r.nominal for r in records),
        "target": sum(r.material_and_excited for r in records),
        "localisable": 0,
        "diverged": sum(bool(r.errors) and not r.flagged for r in records),
        "workers": workers,
        "wall_s": time.perf_counter() - t0,
        "out_dir": str(out_dir),
    }
    return records, summary, meta


def to_markdown(summary: dict[str, Any], meta: dict[str, Any]) -> str:
    """The linear benchmark's table with this distribution in place of its own (the
    linear plant's localisability oracle does not apply: every count of it is 0)."""
    from monitor.random_draws import DISTRIBUTION as LINEAR

    for figures in summary.values():
        for miss in figures["misses"]:
            miss["localisable"] = {e: v or 0.0 for e, v in miss["localisable"].items()}
    return linear.to_markdown(summary, meta).replace(LINEAR, DISTRIBUTION)
