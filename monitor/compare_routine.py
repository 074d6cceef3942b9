"""``mpm compare --random N --routine``: the always-on monitor over routine days.

Each draw is a routine day (:mod:`monitor.routine_draws`) saved as a scenario file,
replayed through the daemon's logic (:func:`monitor.replay.replay`: scheduler,
windows, evidence across windows, proposals auto-approved and applied) once per
detector. Draws run in a process pool, BLAS capped to one thread per worker.

Truth per draw, from nothing of the detectors: the mismatched elements and their
onsets (the scenario's), and whether each is material by its effect on the controller
in the closed-loop set-point step tests (:mod:`sim.closed_loop_truth`: the tracking
cost of a noise-free step on some CV rises by more than 20% with that element alone
wrong). Scores: exact localisation by the end (the elements the day's proposals name
are the true ones) and the time from the last onset to it; draws whose proposals name
a wrong element; false proposals per plant-day on nominal days with an exact Poisson
95% upper bound; plans proposed (none until a planner is installed).
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import chi2

from monitor.random_draws import scenario_toml
from monitor.random_scoring import clopper_pearson, rate_text
from monitor.routine_draws import ROUTINE_DISTRIBUTION, draw_routine_day
from sim.closed_loop_truth import degradation, is_material

__all__ = ["RoutineRecord", "poisson_upper", "run_routine", "summarise_routine", "to_markdown"]


@dataclass(frozen=True)
class RoutineRecord:
    """One routine day under one detector: truth, proposals, and when each came."""

    index: int
    file: str
    detector: str
    duration_h: float
    truth: tuple[str, ...]
    onsets_h: dict[str, float]
    material: dict[str, float]
    proposals: list[tuple[float, tuple[str, ...]]]
    plans: int = 0
    analyses: int = 0
    wall_s: float = 0.0
    errors: int = 0
    timeline_evidence: dict[str, str] = field(default_factory=dict)  # at the end

    @property
    def nominal(self) -> bool:
        return not self.truth

    @property
    def material_draw(self) -> bool:
        return bool(self.truth) and all(is_material(self.material[e]) for e in self.truth)

    @property
    def proposed(self) -> set[str]:
        return {e for _, els in self.proposals for e in els}

    @property
    def exact(self) -> bool:
        return bool(self.truth) and self.proposed == set(self.truth)

    @property
    def wrong(self) -> bool:
        return bool(self.proposed - set(self.truth))

    @property
    def time_to_exact_h(self) -> float | None:
        """Hours from the last onset until the proposals first name exactly the truth."""
        if not self.exact:
            return None
        named: set[str] = set()
        for t, els in self.proposals:
            named |= set(els)
            if named == set(self.truth):
                return t - max(self.onsets_h.values())
        return None


_WORKER: dict[str, Any] = {}


def _init_worker(detectors: Sequence[str], config_path: str | None) -> None:
    from monitor.analysis import build_analysis
    from monitor.config import load_config

    base = load_config(config_path)
    _WORKER["runs"] = {}
    for d in detectors:
        config, _ = base.with_plugins(d, None)
        _WORKER["runs"][d] = (config, build_analysis(config.analysis))


def _run_one(task: tuple[int, str]) -> list[RoutineRecord]:
    from monitor.replay import replay
    from sim.model import paper_model
    from sim.scenario import load_scenario

    index, path = task
    scenario = load_scenario(path)
    model = paper_model()
    truth = tuple(scenario.mismatched_elements)
    onsets = {m.element: m.at_h for m in scenario.mismatches if m.element in truth}
    material = degradation(scenario.plant_model(model), model, truth)
    out = []
    for name, (config, analysis) in _WORKER["runs"].items():
        r = replay(scenario, config, analysis=analysis, plans=False)
        last = r.timeline[-1].get("evidence", {}) if r.timeline else {}
        out.append(
            RoutineRecord(
                index, path, name, scenario.duration_h, truth, onsets, material,
                [(float(p["t_h"]), tuple(p["elements"])) for p in r.proposals],
                len(r.plans), len(r.timeline), r.wall_s,
                sum("error" in e for e in r.timeline), dict(last),
            )
        )  # fmt: skip
    return out


def poisson_upper(k: int, exposure: float, level: float = 0.95) -> float:
    """One-sided exact upper bound of a Poisson rate: ``k`` events over ``exposure``."""
    return float(chi2.ppf(level, 2 * k + 2) / 2 / exposure) if exposure > 0 else float("inf")


def summarise_routine(records: Sequence[RoutineRecord], detectors: Sequence[str]) -> dict[str, Any]:
    """Per detector: exact, time to exact, wrong, nominal false proposals, plans."""
    out: dict[str, Any] = {}
    for d in detectors:
        rs = [r for r in records if r.detector == d]
        material = [r for r in rs if r.material_draw]
        mismatch = [r for r in rs if not r.nominal]
        nominal = [r for r in rs if r.nominal]
        times = [t for r in material if (t := r.time_to_exact_h) is not None]
        false = sum(len(r.proposals) for r in nominal)
        days = sum(r.duration_h for r in nominal) / 24.0
        exact_k = sum(r.exact for r in material)
        wrong_k = sum(r.wrong for r in mismatch)
        out[d] = {
            "exact_material": [exact_k, len(material)],
            "exact_material_ci": list(clopper_pearson(exact_k, len(material))),
            "median_time_to_exact_h": statistics.median(times) if times else None,
            "wrong_element": [wrong_k, len(mismatch)],
            "wrong_element_ci": list(clopper_pearson(wrong_k, len(mismatch))),
            "nominal_false_proposals": false,
            "nominal_plant_days": days,
            "false_per_plant_day": false / days if days else None,
            "false_per_plant_day_upper95": poisson_upper(false, days),
            "false_per_30_days_upper95": 30 * poisson_upper(false, days),
            "nominal_days_with_a_proposal": [sum(bool(r.proposals) for r in nominal), len(nominal)],
            "plans": sum(r.plans for r in rs),
            "analyses": sum(r.analyses for r in rs),
            "errors": sum(r.errors for r in rs),
        }
    return out


def to_markdown(summary: dict[str, Any], meta: dict[str, Any]) -> str:
    """The distribution, then one row per detector (rates with 95% intervals)."""
    lines = [
        f"Routine days: {meta['draws']} drawn from seed {meta['random_seed']} "
        f"({meta['nominal']} nominal, {meta['mismatch']} with mismatches, "
        f"{meta['material']} of them material); distribution:",
        "",
        ROUTINE_DISTRIBUTION,
        "",
        "| detector | exact by the end (material) | median time to it | wrong element "
        "| false proposals per plant-day (95% upper) | plans |",
        "|---|---|---|---|---|---|",
    ]
    for d, s in summary.items():
        t = s["median_time_to_exact_h"]
        rate = s["false_per_plant_day"]
        lines.append(
            f"| {d} | {rate_text(*s['exact_material'])} | "
            f"{'-' if t is None else f'{t:.1f} h'} | {rate_text(*s['wrong_element'])} | "
            f"{s['nominal_false_proposals']} in {s['nominal_plant_days']:.1f} days: "
            f"{'-' if rate is None else f'{rate:.3f}'} "
            f"({s['false_per_plant_day_upper95']:.3f}; per 30 days "
            f"{s['false_per_30_days_upper95']:.2f}) | {s['plans']} |"
        )
    lines += ["", f"wall {meta['wall_s']:.0f} s on {meta['workers']} workers"]
    return "\n".join(lines)


def run_routine(
    count: int,
    seed: int,
    detectors: Sequence[str],
    out_dir: Path,
    *,
    config_path: str | None = None,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[list[RoutineRecord], dict[str, Any], dict[str, Any]]:
    """Draw ``count`` routine days from ``seed`` into ``out_dir`` and replay ``detectors``."""
    from monitor.config import load_config
    from sim.scenario import load_scenario

    t0 = time.perf_counter()
    load_config(config_path)  # a bad config fails here, before anything is drawn
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    tasks = []
    for index in range(count):
        path = out_dir / f"routine-{index:04d}.toml"
        path.write_text(scenario_toml(draw_routine_day(rng, index)))
        load_scenario(path)
        tasks.append((index, str(path)))
    workers = workers or max(1, os.cpu_count() or 1)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    records: list[RoutineRecord] = []
    with ProcessPoolExecutor(
        workers,
        mp_context=get_context("spawn"),
        initializer=_init_worker,
        initargs=(tuple(detectors), config_path),
    ) as pool:
        for done, batch in enumerate(pool.map(_run_one, tasks, chunksize=1), start=1):
            records.extend(batch)
            if progress is not None:
                progress(f"{done}/{count} days, {time.perf_counter() - t0:.0f} s")
    summary = summarise_routine(records, detectors)
    first = [r for r in records if r.detector == detectors[0]]
    meta = {
        "draws": count,
        "random_seed": seed,
        "nominal": sum(r.nominal for r in first),
        "mismatch": sum(not r.nominal for r in first),
        "material": sum(r.material_draw for r in first),
        "workers": workers,
        "wall_s": time.perf_counter() - t0,
        "out_dir": str(out_dir),
    }
    return records, summary, meta


def record_dict(record: RoutineRecord) -> dict[str, Any]:
    """A record as JSON data, with its derived scores."""
    return {
        **asdict(record),
        "exact": record.exact,
        "wrong": record.wrong,
        "material_draw": record.material_draw,
        "time_to_exact_h": record.time_to_exact_h,
    }
