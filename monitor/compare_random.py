"""``mpm compare --random N``: detectors on scenarios drawn at random, scored against truth.

Each draw is a scenario (:mod:`monitor.random_draws`)
saved as a TOML file, so any case reruns with ``mpm study FILE`` (its ``mismatch`` run
is the window scored here: the drawn plant under the original model, the study's
second random stream). The configured excitation check runs once per window and
every detector sees the same window and result. Draws run in a process pool over
the machine's cores, BLAS capped to one thread per worker.

Truth per draw, from nothing of the detectors: the mismatched elements; whether each
is material, by its effect on the controller in closed-loop set-point step tests
(:mod:`sim.closed_loop_truth`); and whether the window could localise it, by the
oracle's lambda (:mod:`monitor.localisability`). Rates with confidence intervals and
the lambda bins are :mod:`monitor.random_scoring`'s.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from monitor.localisability import LOCALISABLE, localisability, oracle_power, true_changes
from monitor.random_draws import DISTRIBUTION, draw_scenario, scenario_toml
from monitor.random_scoring import by_lambda, intervals, rate_text
from sim.closed_loop_truth import DEGRADATION_THRESHOLD, degradation, is_material

__all__ = ["RandomRecord", "run_random", "summarise", "to_markdown"]


@dataclass(frozen=True)
class RandomRecord:
    """One draw: truth, materiality (closed-loop cost rise per true element), excitation,
    and every detector's flags."""

    index: int
    file: str
    truth: tuple[str, ...]
    material: dict[str, float]
    excited: dict[str, bool]
    flagged: dict[str, tuple[str, ...]]
    insufficient: dict[str, bool]
    errors: dict[str, str] = field(default_factory=dict)
    detection_s: dict[str, float] = field(default_factory=dict)
    verdicts: dict[str, dict[str, str]] = field(default_factory=dict)  # of the true elements
    reasons: dict[str, dict[str, str]] = field(default_factory=dict)  # why, where said
    localisable: dict[str, float] = field(default_factory=dict)  # oracle lambda per element

    @property
    def nominal(self) -> bool:
        return not self.truth

    @property
    def material_draw(self) -> bool:
        """A mismatch draw whose every true element is material (closed loop)."""
        return bool(self.truth) and all(is_material(self.material[e]) for e in self.truth)

    @property
    def material_and_excited(self) -> bool:
        return self.material_draw and all(self.excited[e] for e in self.truth)

    @property
    def lambda_min(self) -> float:
        """The smallest oracle lambda of the true elements (inf on a nominal draw)."""
        return min((self.localisable.get(e, 0.0) for e in self.truth), default=math.inf)

    @property
    def oracle_power(self) -> float:
        """Probability the oracle finds every true element (product of its powers)."""
        return math.prod(oracle_power(self.localisable.get(e, 0.0)) for e in self.truth)

    @property
    def localisable_target(self) -> bool:
        """Material, and each true error localisable by the oracle (lambda >= 25)."""
        return self.material_draw and self.lambda_min >= LOCALISABLE

    def exact(self, detector: str) -> bool:
        return detector not in self.errors and set(self.flagged[detector]) == set(self.truth)


_WORKER: dict[str, Any] = {}


def _init_worker(detectors: Sequence[str], config_path: str | None) -> None:
    from monitor.config import load_config
    from monitor.detector_variants import build_variant
    from monitor.plugin_manager import get_plugin_manager

    config = load_config(config_path)
    host = get_plugin_manager()
    a = config.analysis
    _WORKER["config"] = config
    _WORKER["check"] = host.build_excitation_check(
        a.excitation, a.options_for("excitation_checks", a.excitation)
    )
    _WORKER["detectors"] = {d: build_variant(host, config, d) for d in detectors}


def _run_one(task: tuple[int, str]) -> RandomRecord:
    from monitor.errors import PluginError
    from monitor.study import run_streams, simulate_run
    from monitor.window import Window
    from sim.model import element_index, paper_model
    from sim.operating_point import PAPER_OPERATING_POINT as OP
    from sim.scenario import load_scenario

    index, path = task
    scenario = load_scenario(path)
    model = paper_model()
    plant = scenario.plant_model(model)
    traj = simulate_run(scenario, plant, model, _WORKER["config"], run_streams(scenario.seed)[1])
    window = Window.from_trajectory(traj, model, OP)
    truth = tuple(scenario.mismatched_elements)
    excitation = _WORKER["check"].check(window)
    mvs = model.mv_names
    excited = {e: excitation.mv_ok(mvs[element_index(e)[1]]) for e in truth}
    flagged, insufficient, errors, seconds, verdicts, reasons = {}, {}, {}, {}, {}, {}
    for name, det in _WORKER["detectors"].items():
        t0 = time.perf_counter()
        try:
            result = det.detect(window, excitation)
            flagged[name] = tuple(result.flagged)
            verdicts[name] = {e: result.elements[e].verdict for e in truth}
            reasons[name] = {e: _reason(result.elements[e]) for e in truth}
            insufficient[name] = any(
                v.verdict == "insufficient_excitation" for v in result.elements.values()
            )
        except PluginError as err:
            flagged[name], insufficient[name], errors[name] = (), False, str(err)
        seconds[name] = time.perf_counter() - t0
    changes = true_changes(window, plant, truth)
    return RandomRecord(
        index, path, truth, degradation(plant, model, truth), excited, flagged, insufficient,
        errors, seconds, verdicts, reasons, localisability(window, scenario, changes),
    )  # fmt: skip


def _reason(verdict: Any) -> str:
    """Why a true element got its verdict: the detector's reason, else its bound."""
    reason = str(verdict.details.get("reason", ""))
    b, t = verdict.bound, verdict.threshold
    if not reason and verdict.verdict == "inconclusive" and b is not None and t is not None:
        reason = f"bound {b:.3g} above threshold {t:.3g}" if b > t else ""
    return reason


MISS_CAUSES = {
    "extra": "flags an element that is not mismatched",
    "ok": "calls a mismatched element ok",
    "rival": "another element of the row fits the data as well",
    "bound": "the window could not show a material error",
    "other": "another reason (see the verdicts)",
}
"""Why a material draw was missed, in the order they are checked."""
UNSEEN = ("a material error could not be seen", "a material gain error would", "bound ")
"""How the built-in detectors' reasons begin when the window could not show the error."""


def miss_cause(record: RandomRecord, detector: str) -> str:
    """The key in :data:`MISS_CAUSES` of a miss of ``detector`` on ``record``."""
    if set(record.flagged[detector]) - set(record.truth):
        return "extra"
    missed = [e for e in record.truth if e not in record.flagged[detector]]
    verdicts = record.verdicts.get(detector, {})
    reasons = record.reasons.get(detector, {})
    if any(verdicts.get(e) == "ok" for e in missed):
        return "ok"
    if any(reasons.get(e, "").startswith("fits about as well") for e in missed):
        return "rival"
    if any(reasons.get(e, "").startswith(UNSEEN) for e in missed):
        return "bound"
    return "other"


def summarise(records: Sequence[RandomRecord], detectors: Sequence[str]) -> dict[str, Any]:
    """Per detector: exact rates, recall and false-positive rate (pooled and per element),
    misses."""
    from sim.model import ELEMENT_NAMES

    nominal = [r for r in records if r.nominal]
    target = [r for r in records if r.material_draw]
    localisable = [r for r in records if r.localisable_target]
    mismatch = [r for r in records if not r.nominal]
    out: dict[str, Any] = {}
    for d in detectors:
        true_pos = sum(len(set(r.truth) & set(r.flagged[d])) for r in mismatch)
        positives = sum(len(r.truth) for r in mismatch)
        false_pos = sum(len(set(r.flagged[d]) - set(r.truth)) for r in records)
        negatives = sum(9 - len(r.truth) for r in records)
        misses = [
            {
                "file": r.file,
                "truth": list(r.truth),
                "flagged": list(r.flagged[d]),
                "verdicts": r.verdicts.get(d, {}),
                "reasons": r.reasons.get(d, {}),
                "cause": miss_cause(r, d),
                "localisable": {e: r.localisable.get(e) for e in r.truth},
            }
            for r in target
            if not r.exact(d)
        ]
        causes = {k: sum(m["cause"] == k for m in misses) for k in MISS_CAUSES}
        times = [r.detection_s[d] for r in records if d in r.detection_s]
        per_element = {
            e: {
                "recall": [
                    sum(e in r.truth and e in r.flagged[d] for r in records),
                    sum(e in r.truth for r in records),
                ],
                "false_positive": [
                    sum(e not in r.truth and e in r.flagged[d] for r in records),
                    sum(e not in r.truth for r in records),
                ],
            }
            for e in ELEMENT_NAMES
        }
        out[d] = {
            "exact_material": [sum(r.exact(d) for r in target), len(target)],
            "exact_material_excited": [
                sum(r.exact(d) for r in target if r.material_and_excited),
                sum(r.material_and_excited for r in target),
            ],
            "exact_all": [sum(r.exact(d) for r in records), len(records)],
            "exact_localisable": [sum(r.exact(d) for r in localisable), len(localisable)],
            "exact_mismatch": [sum(r.exact(d) for r in mismatch), len(mismatch)],
            "false_alarm_nominal": [sum(bool(r.flagged[d]) for r in nominal), len(nominal)],
            "wrong_element": [
                sum(bool(set(r.flagged[d]) - set(r.truth)) for r in records),
                len(records),
            ],
            "recall": [true_pos, positives],
            "false_positive_elements": [false_pos, negatives],
            "per_element": per_element,
            "insufficient_excitation": [sum(r.insufficient[d] for r in records), len(records)],
            "errors": sum(d in r.errors for r in records),
            "detection_s_median": float(np.median(times)) if times else None,
            "misses": misses,
            "miss_causes": causes,
            "by_lambda": by_lambda(records, d),
        }
        out[d]["ci"] = intervals(out[d])
    return out


def to_markdown(summary: dict[str, Any], meta: dict[str, Any]) -> str:
    """The README table: what was drawn first, then the rates, then the misses."""
    from monitor.compare import DEFAULT_DETECTORS

    rank = {d: n for n, d in enumerate(DEFAULT_DETECTORS)}
    dets = sorted(summary, key=lambda d: (rank.get(d, len(rank)), d))
    rows = [
        (f"exact, material mismatch (oracle lambda >= {LOCALISABLE:g})", "exact_localisable"),
        ("exact, material mismatch (any lambda)", "exact_material"),
        ("... of those, with excited MVs", "exact_material_excited"),
        ("exact, every mismatch draw", "exact_mismatch"),
        ("exact, all draws", "exact_all"),
        ("false alarm on nominal draws (anything flagged)", "false_alarm_nominal"),
        ("draws with an element flagged that is not mismatched", "wrong_element"),
        ("recall of mismatched elements", "recall"),
        ("false-positive rate per element", "false_positive_elements"),
        ("draws with an insufficient_excitation element", "insufficient_excitation"),
    ]
    lines = [
        f"{meta['draws']} draws, `--random-seed {meta['random_seed']}`: {meta['nominal']} "
        f"nominal, {meta['mismatch']} with a mismatch, {meta['target']} of them material "
        f"(a closed-loop set-point step test's cost up more than "
        f"{100 * DEGRADATION_THRESHOLD:g}%), "
        f"{meta.get('localisable', 0)} of these localisable (lambda >= {LOCALISABLE:g}); "
        "rates with 95% Clopper-Pearson intervals (%); distribution:",
        "",
        DISTRIBUTION,
        "",
        f"| measure | {' | '.join(dets)} |",
        "|---|" + "---|" * len(dets),
    ]
    for label, key in rows:
        lines.append(f"| {label} | " + " | ".join(rate_text(*summary[d][key]) for d in dets) + " |")
    med = [summary[d]["detection_s_median"] for d in dets]
    lines.append("| detection time (median) | " + " | ".join(
        f"{m:.3f} s" if m is not None else "-" for m in med) + " |")  # fmt: skip
    if meta.get("plant") != "circuit":  # the oracle is the linear plant's
        lines += _lambda_table(summary, dets)
    lines += ["", "Per element: recall (flagged where mismatched), false positives (FP: flagged"]
    lines += ["where not):", ""]
    lines += [f"| element | {' | '.join(dets)} |", "|---|" + "---|" * len(dets)]
    for e in summary[dets[0]]["per_element"] if dets else ():
        cells = []
        for d in dets:
            pe = summary[d]["per_element"][e]
            cells.append(f"recall {pe['recall'][0]}/{pe['recall'][1]}, "
                         f"FP {pe['false_positive'][0]}/{pe['false_positive'][1]}")  # fmt: skip
        lines.append(f"| {e} | " + " | ".join(cells) + " |")
    for d in dets:
        misses = summary[d]["misses"]
        if misses:
            avoidable = sum(min(m["localisable"].values()) >= LOCALISABLE for m in misses)
            lines += ["", f"`{d}` misses on material draws ({len(misses)}, "
                      f"{avoidable} of them localisable): "
                      + "; ".join(f"{MISS_CAUSES[k]} {n}"
                                  for k, n in summary[d]["miss_causes"].items() if n)]  # fmt: skip
            lines += [
                f"- `{Path(m['file']).name}`: truth {', '.join(m['truth'])}; flagged "
                f"{', '.join(m['flagged']) or 'nothing'}; "
                + ", ".join(
                    f"{e} {v}" + (f" ({m['reasons'][e]})" if m["reasons"].get(e) else "")
                    for e, v in m["verdicts"].items()
                )
                + "; oracle lambda "
                + ", ".join(f"{e} {lam:.3g}" for e, lam in m["localisable"].items())
                for m in misses[:20]
            ]
            if len(misses) > 20:
                lines.append(f"- ... and {len(misses) - 20} more (`--json`)")
    return "\n".join(lines)


def _lambda_table(summary: dict[str, Any], dets: Sequence[str]) -> list[str]:
    """Exact on material draws by lambda bin, beside the oracle's own expected rate."""
    lines = ["", "Exact on material draws by the smallest oracle lambda of the truth, beside",
             "the oracle's own expected rate (mean of the product of Phi(sqrt(lambda) - 3.29)):",
             "", f"| lambda | draws | oracle | {' | '.join(dets)} |",
             "|---|---|---|" + "---|" * len(dets)]  # fmt: skip
    for n, row in enumerate(summary[dets[0]]["by_lambda"] if dets else ()):
        power = row["oracle_power"]
        lines.append(f"| {row['bin']} | {row['draws']} | "
                     + (f"{100 * power:.1f}%" if power is not None else "-") + " | "
                     + " | ".join(rate_text(summary[d]["by_lambda"][n]["exact"], row["draws"])
                                  for d in dets) + " |")  # fmt: skip
    return lines


def run_random(
    count: int,
    seed: int,
    detectors: Sequence[str],
    out_dir: Path,
    *,
    config_path: str | None = None,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> tuple[list[RandomRecord], dict[str, Any], dict[str, Any]]:
    """Draw ``count`` scenarios from ``seed`` into ``out_dir`` and score ``detectors``."""
    from monitor.config import load_config
    from monitor.detector_variants import build_variant, parse_variant
    from monitor.errors import PluginError
    from monitor.plugin_manager import get_plugin_manager
    from sim.scenario import load_scenario

    t0 = time.perf_counter()
    config = load_config(config_path)  # a bad config fails here, before anything is drawn
    host = get_plugin_manager()
    for d in detectors:
        if parse_variant(d).name not in host.detectors:
            raise PluginError(
                f"no detector named {d!r} (have: {', '.join(sorted(host.detectors))})"
            )
        build_variant(host, config, d)  # and a bad option (NAME:key=value) here too
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    tasks = []
    for index in range(count):
        path = out_dir / f"random-{index:04d}.toml"
        path.write_text(scenario_toml(draw_scenario(rng, index)))
        load_scenario(path)  # each draw is a valid scenario file
        tasks.append((index, str(path)))
    workers = workers or max(1, os.cpu_count() or 1)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"  # inherited by the spawned workers before numpy loads
    ctx = get_context("spawn")
    records: list[RandomRecord] = []
    with ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_init_worker, initargs=(tuple(detectors), config_path)
    ) as pool:
        for record in pool.map(_run_one, tasks, chunksize=1):
            records.append(record)
            if progress is not None and (len(records) % 10 == 0 or len(records) == count):
                progress(f"{len(records)}/{count} draws, {time.perf_counter() - t0:.0f} s")
    summary = summarise(records, detectors)
    meta = {
        "draws": count,
        "random_seed": seed,
        "nominal": sum(r.nominal for r in records),
        "mismatch": sum(not r.nominal for r in records),
        "target": sum(r.material_draw for r in records),
        "localisable": sum(r.localisable_target for r in records),
        "workers": workers,
        "wall_s": time.perf_counter() - t0,
        "out_dir": str(out_dir),
    }
    return records, summary, meta
