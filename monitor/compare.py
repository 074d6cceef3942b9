"""``mpm compare``: several detectors on the same closed-loop windows, scored against truth.

For each scenario and seed the study's first two runs are simulated exactly as
:func:`monitor.study.run_study` does (same random streams, same closed loop):
``nominal`` (plant = model, stream 0) and ``mismatch`` (the scenario's plant under the
original model, stream 1). Each window is simulated once; the configured excitation
check runs once on it and every detector gets the same window and the same
excitation result, so the detectors differ in nothing but their statistics.

Truth, per run: the scenario's mismatched elements on the mismatch run and nothing
on the nominal run; a scenario without a set-point change (``no-excitation``)
expects nothing flagged *and* a failed excitation check. A record is exact when
the detector flagged exactly the truth and the excitation check agreed with it.
Detectors run through the plugin host's guards: one that fails to build or raises
is recorded as an error in its rows; the others carry on.

The simulation and plugin modules are imported when a comparison runs, not when the
subcommand is added, so ``mpm --help`` stays fast and a broken plugin cannot break it.
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from monitor.errors import MpmError, PluginError

if TYPE_CHECKING:
    from monitor.analysis import DetectionOutcome
    from monitor.config import Config
    from monitor.plugin_manager import GuardedDetector, PluginHost
    from monitor.types import ExcitationResult
    from monitor.window import Window
    from sim.closed_loop import Trajectory
    from sim.operating_point import OperatingPoint
    from sim.scenario import Scenario

__all__ = ["ComparisonRecord", "ComparisonResult", "Truth", "compare_detectors", "truth_for"]
__all__ += ["COMPARED_RUNS", "DEFAULT_DETECTORS", "DEFAULT_SEEDS"]

WindowCallback = Callable[
    [str, int, str, "Trajectory", "Window", "dict[str, DetectionOutcome]"], None
]

DEFAULT_DETECTORS = ("sensitivity", "partial_correlation", "cross_correlation")
DEFAULT_SEEDS = tuple(range(101, 106))
COMPARED_RUNS = ("nominal", "mismatch")  # monitor.study.RUN_NAMES[:2]; "updated" needs an updater


@dataclasses.dataclass(frozen=True)
class Truth:
    """What a perfect detector reports on one run: these elements, this excitation verdict."""

    flagged: tuple[str, ...]
    excitation_ok: bool

    def describe(self) -> str:
        text = ", ".join(self.flagged) or "nothing"
        return text if self.excitation_ok else f"{text}; excitation check fails"


def truth_for(scenario: Scenario, run: str) -> Truth:
    """The truth of ``run`` ("nominal" or "mismatch") of ``scenario`` (module docstring)."""
    excited = bool(scenario.setpoints)
    flagged = tuple(scenario.mismatched_elements) if run == "mismatch" and excited else ()
    if scenario.plant.is_circuit and run == "mismatch" and excited:
        from sim.circuit_truth import scenario_truth

        flagged = scenario_truth(scenario).material
    return Truth(flagged, excited)


@dataclasses.dataclass(frozen=True)
class ComparisonRecord:
    """One detector on one run of one scenario and seed (``error``: the detector failed)."""

    scenario: str
    seed: int
    run: str
    detector: str
    flagged: tuple[str, ...]
    truth: Truth
    excitation_ok: bool
    detection_s: float
    error: str | None = None

    @property
    def exact(self) -> bool:
        right = (self.flagged, self.excitation_ok) == (self.truth.flagged, self.truth.excitation_ok)
        return self.error is None and right

    def as_dict(self) -> dict[str, Any]:
        return {**dataclasses.asdict(self), "exact": self.exact}


def _cell(records: Sequence[ComparisonRecord]) -> str:
    """``"5/5 exact"``, or what went wrong and how often: ``"3/5 exact; also flags g12 (2x)"``."""
    parts = [f"{sum(r.exact for r in records)}/{len(records)} exact"]
    extra: Counter[str] = Counter()
    missing: Counter[str] = Counter()
    ok = [r for r in records if r.error is None]
    for r in ok:
        extra.update(e for e in r.flagged if e not in r.truth.flagged)
        missing.update(e for e in r.truth.flagged if e not in r.flagged)
    for label, counts in (("also flags", extra), ("misses", missing)):
        if counts:
            parts.append(f"{label} " + ", ".join(f"{e} ({n}x)" for e, n in sorted(counts.items())))
    exc_wrong = sum(r.excitation_ok != r.truth.excitation_ok for r in ok)
    if exc_wrong:
        verdict = "fails" if records[0].truth.excitation_ok else "passes"
        parts.append(f"excitation check {verdict} ({exc_wrong}x)")
    if len(ok) < len(records):
        parts.append(f"detector failed ({len(records) - len(ok)}x)")
    return "; ".join(parts)


@dataclasses.dataclass(frozen=True)
class ComparisonResult:
    """Every record of a comparison and what was compared; as JSON and as a README table."""

    detectors: tuple[str, ...]
    scenarios: tuple[str, ...]
    seeds: tuple[int, ...]
    mismatched: dict[str, tuple[str, ...]]
    records: tuple[ComparisonRecord, ...]
    excitation: str
    config: str
    wall_s: float

    def select(self, scenario: str, run: str, detector: str) -> list[ComparisonRecord]:
        key = (scenario, run, detector)
        return [r for r in self.records if (r.scenario, r.run, r.detector) == key]

    def rows(self) -> list[dict[str, str]]:
        """The table: each scenario's mismatch run; both runs when both have plant = model.

        A mismatch scenario's nominal run is left out: among the bundled scenarios it
        repeats the ``nominal`` scenario's nominal run (same streams, set-points and
        noise), except in ``no-excitation``. Every record is in :meth:`as_dict`.
        """
        out = []
        for s in self.scenarios:
            for run in ("mismatch",) if self.mismatched[s] else COMPARED_RUNS:
                label = run if self.mismatched[s] or run == "nominal" else f"{run} (plant = model)"
                first = self.select(s, run, self.detectors[0])[0]
                row = {"scenario": s, "run": label, "truth": first.truth.describe()}
                out.append(row | {d: _cell(self.select(s, run, d)) for d in self.detectors})
        return out

    def as_dict(self) -> dict[str, Any]:
        """Everything, JSON-ready: what was compared, the table rows, every record."""
        out = {k: v for k, v in dataclasses.asdict(self).items() if k != "records"}
        out |= {"runs": COMPARED_RUNS, "summary": self.rows()}
        out["records"] = [r.as_dict() for r in self.records]
        result: dict[str, Any] = json.loads(json.dumps(out))  # tuples to lists, as JSON reads
        return result

    def to_markdown(self) -> str:
        """The README table, a median detection time per detector, and what "exact" means."""
        rows = [list(r.values()) for r in self.rows()]
        times = []
        for d in self.detectors:
            secs = [r.detection_s for r in self.records if r.detector == d and r.error is None]
            times.append(f"{statistics.median(secs):.3f} s" if secs else "-")
        rows.append(["detection time (median)", "", "", *times])
        head = ["scenario", "run", "truth", *self.detectors]
        lines = [f"| {' | '.join(head)} |", "|" + "---|" * len(head)]
        lines += [f"| {' | '.join(r)} |" for r in rows]
        lines += [
            "",
            f"Seeds {', '.join(map(str, self.seeds))}; excitation check `{self.excitation}`; "
            f"config `{self.config}`. Exact: flags exactly the truth and the excitation check "
            "agrees. The nominal runs of the mismatch scenarios are in `mpm compare --json`.",
        ]
        return "\n".join(lines)


def _detect_all(
    window: Window,
    check: Callable[[Window], ExcitationResult],
    detectors: dict[str, GuardedDetector | str],
    blank: ComparisonRecord,
    outcomes: dict[str, DetectionOutcome] | None = None,
) -> list[ComparisonRecord]:
    """The excitation check once, then every detector on the same window and result.

    ``outcomes``, when given, receives each detector's full outcome (for a recording).
    """
    _ = window.residuals  # the model's open-loop simulation, shared; in no detector's time
    try:
        excitation: ExcitationResult | None = check(window)
        exc_error = None
    except PluginError as err:
        excitation, exc_error = None, f"excitation check failed: {err}"
    base = dataclasses.replace(blank, excitation_ok=bool(excitation and excitation.ok))
    out = []
    for name, det in detectors.items():
        if isinstance(det, str) or excitation is None:
            error = det if isinstance(det, str) else exc_error
            out.append(dataclasses.replace(base, detector=name, error=error))
            continue
        t0 = time.perf_counter()
        result = None
        try:
            result = det.detect(window, excitation)
            flagged, error = tuple(result.flagged), None
        except PluginError as err:
            flagged, error = (), str(err)
        seconds = time.perf_counter() - t0
        if outcomes is not None:
            from monitor.analysis import DetectionOutcome

            outcomes[name] = DetectionOutcome(name, result, error, seconds)
        out.append(
            dataclasses.replace(
                base, detector=name, flagged=flagged, detection_s=seconds, error=error
            )
        )
    return out


def compare_detectors(
    detectors: Sequence[str],
    scenarios: Sequence[str],
    seeds: Sequence[int],
    config: Config,
    *,
    host: PluginHost | None = None,
    op: OperatingPoint | None = None,
    progress: Callable[[str], None] | None = None,
    on_window: WindowCallback | None = None,
) -> ComparisonResult:
    """Run ``detectors`` on the nominal and mismatch runs of each scenario and seed.

    ``scenarios`` are bundled names or paths. An unknown detector raises
    :class:`PluginError` and a bad plugin option :class:`ConfigError`, both before
    anything is simulated; a detector whose factory or run fails is recorded in its
    rows. ``progress`` is called once per scenario and seed (both runs done);
    ``on_window(scenario, seed, run, trajectory, window, outcomes)`` after each run's
    detectors (``mpm compare --rrd`` records them).
    """
    from monitor.detector_variants import build_variant, parse_variant
    from monitor.plugin_manager import get_plugin_manager
    from monitor.study import run_streams, simulate_run
    from monitor.window import Window
    from sim.model import paper_model
    from sim.operating_point import PAPER_OPERATING_POINT
    from sim.plant_spec import controller_model
    from sim.scenario import load_scenario

    t_start = time.perf_counter()
    names, seeds = tuple(dict.fromkeys(detectors)), tuple(dict.fromkeys(seeds))
    loaded = {s.name: s for s in (load_scenario(n) for n in scenarios)}
    if not (names and loaded and seeds):
        raise MpmError("compare needs at least one detector, one scenario and one seed")
    host = host or get_plugin_manager()
    analysis, opts = config.analysis, config.analysis.options_for
    check = host.build_excitation_check(
        analysis.excitation, opts("excitation_checks", analysis.excitation)
    )
    built: dict[str, GuardedDetector | str] = {}
    for name in names:
        try:
            built[name] = build_variant(host, config, name)
        except PluginError as err:
            if parse_variant(name).name not in host.detectors:
                raise  # a misspelt name: say so (with the available ones) before simulating
            built[name] = str(err)  # its factory failed: recorded in its rows

    op = op or PAPER_OPERATING_POINT
    records: list[ComparisonRecord] = []
    for scenario in loaded.values():
        t0 = time.perf_counter()
        model = controller_model(scenario.plant, paper_model())
        plants = {"nominal": model, "mismatch": scenario.plant_model(model)}
        for seed in seeds:
            streams = run_streams(seed)
            for index, run in enumerate(COMPARED_RUNS):
                trajectory = simulate_run(
                    scenario, plants[run], model, config, streams[index], op=op,
                    changed=run != "nominal",
                )  # fmt: skip
                window = Window.from_trajectory(trajectory, model, op)
                truth = truth_for(scenario, run)
                blank = ComparisonRecord(scenario.name, seed, run, "", (), truth, False, 0.0)
                outcomes: dict[str, DetectionOutcome] | None = {} if on_window else None
                records += _detect_all(window, check.check, built, blank, outcomes)
                if on_window is not None and outcomes is not None:
                    on_window(scenario.name, seed, run, trajectory, window, outcomes)
            if progress is not None:
                progress(f"{scenario.name} seed {seed} ({time.perf_counter() - t0:.1f} s)")
    return ComparisonResult(
        detectors=names,
        scenarios=tuple(loaded),
        seeds=seeds,
        mismatched={n: tuple(s.mismatched_elements) for n, s in loaded.items()},
        records=tuple(records),
        excitation=analysis.excitation,
        config=config.source,
        wall_s=time.perf_counter() - t_start,
    )
