"""``mpm replay``: the daemon's logic over a scenario in plant time, with no Zenoh.

The plant runs under MPC (:class:`sim.live.LiveLoop`, what ``mpm sim`` runs, so the
same seed gives the same samples) and its rows go, one check interval at a time, to
the daemon's scheduler (:class:`~monitor.runtime.scheduler.PlantSchedule`); each
window it decides to analyse goes through the same excitation check, detector and
updater (:class:`~monitor.analysis.Analysis`), the evidence across windows
(:mod:`monitor.evidence`) and its confirmation of the window's flags. A confirmed
finding is a proposal; approved (``approve="all"``, the default, or only the
``"first"``, or ``"none"``), it redesigns the controller from the next sample on,
after the same plausibility check the controller makes, and the scheduler and the
evidence move to the new model. With ``plans`` on, a window that flags nothing but
leaves elements unsettled asks the built-in planner for an excitation plan
(:class:`~monitor.plans.replay_hook.ReplayPlanner`): signed, approved unless
``approve="none"``, and run by the controller loop, which checks the signatures
itself. Analyses run only when the scheduler says so.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from monitor.analysis import Analysis, build_analysis
from monitor.config import Config, MonitorSettings
from monitor.evidence import AlarmBudget, EvidenceLedger
from monitor.evidence.gate import confirm, unflagged_alarms
from monitor.plans.offline import detector_bounds
from monitor.plans.replay_hook import ReplayPlanner
from monitor.runtime.scheduler import ModelInForce, PlantSchedule, cut, gate_verdicts
from monitor.wire.schema import ApprovedModel, ElementParams
from sim.closed_loop import sample_times
from sim.live import LiveLoop
from sim.scenario import Scenario

__all__ = ["APPROVALS", "ReplayResult", "replay"]

FloatArray = NDArray[np.float64]
APPROVALS = ("all", "first", "none")


class _Rows:
    """Every row of the run so far (MV, CV, SP), read back like the daemon's ring."""

    def __init__(self, n: int, width: int) -> None:
        self.data = np.full((n, width), np.nan)

    def rows(self, a: int, b: int) -> FloatArray:
        return self.data[a:b]


@dataclass
class ReplayResult:
    """The run's timeline (one entry per analysis), proposals, plans and model versions."""

    scenario: str
    seed: int
    duration_h: float
    timeline: list[dict[str, Any]] = field(default_factory=list)
    proposals: list[dict[str, Any]] = field(default_factory=list)
    plans: list[dict[str, Any]] = field(default_factory=list)
    versions: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    checks: int = 0
    wall_s: float = 0.0

    @property
    def proposed(self) -> list[str]:
        """The elements the run's proposals name, sorted."""
        return sorted({e for p in self.proposals for e in p["elements"]})

    def as_dict(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario,
            "seed": self.seed,
            "duration_h": self.duration_h,
            "proposed": self.proposed,
            "proposals": self.proposals,
            "plans": self.plans,
            "versions": self.versions,
            "events": self.events,
            "checks": self.checks,
            "analyses": len(self.timeline),
            "wall_s": self.wall_s,
            "timeline": self.timeline,
        }


def replay(
    scenario: Scenario,
    config: Config,
    *,
    seed: int | None = None,
    approve: str = "all",
    analysis: Analysis | None = None,
    plant: str = "mill",
    plans: bool = True,
    progress: Callable[[str], None] | None = None,
) -> ReplayResult:
    """Run ``scenario`` under the daemon's scheduler, analysis and evidence in plant time."""
    if approve not in APPROVALS:
        raise ValueError(f"approve must be one of {APPROVALS}, got {approve!r}")
    t0 = time.perf_counter()
    loop = LiveLoop(scenario, config.controller, plant=plant, seed=seed)
    analysis = analysis or build_analysis(config.analysis)
    planner = _planner(config, analysis, loop, plant, approve) if plans else None
    settings: MonitorSettings = config.monitor
    model = loop.model
    T = model.sample_time_h
    n_cv, n_mv = model.shape
    N = len(sample_times(scenario.duration_h, T))
    op = loop.op
    schedule = PlantSchedule(settings, T, n_mv)
    schedule.set_model(ModelInForce(model, 0, op.u0, op.y0))
    schedule.start(0)
    ledger = EvidenceLedger(AlarmBudget(check_interval_h=settings.check_interval_h))
    ring = _Rows(N, n_mv + 2 * n_cv)
    out = ReplayResult(scenario.name, loop.seed, scenario.duration_h)
    out.versions.append({"version": loop.version, "from_t_h": 0.0, "proposal": None})
    approved = 0
    while loop.n < N:
        first = loop.n
        take = min(schedule.check_n - first % schedule.check_n, N - first)
        for _ in range(take):
            seq, y, u, r = loop.step()
            ring.data[seq, :n_mv], ring.data[seq, n_mv : n_mv + n_cv] = u, y
            ring.data[seq, n_mv + n_cv :] = r
        for decision, full in schedule.feed(first, ring.rows(first, first + take), ring):
            out.checks += 1
            if full is None:
                continue
            window = cut(full, decision)
            detection = analysis.detect(window)
            update = analysis.update(window, detection)
            entry: dict[str, Any] = {
                "t_h": decision.to_seq * T,
                "from_t_h": decision.from_seq * T,
                "model_version": loop.version,
                "window_flagged": detection.flagged,
            }
            proposal: dict[str, Any] | None = None
            if detection.result is not None:
                span = (decision.from_seq, decision.to_seq)
                evidence = ledger.add(plant, loop.version, T, span, detection.result)
                detection, update = confirm(detection, update, evidence)
                evidence_result = detection.result
                assert evidence_result is not None
                entry["verdicts"] = {
                    n: v["verdict"] for n, v in gate_verdicts(evidence_result).items()
                }
                entry["evidence"] = {n: e.verdict for n, e in evidence.items()}
                entry["onsets_t_h"] = {
                    n: e.onset_t_h for n, e in evidence.items() if e.onset_t_h is not None
                }
                if unflagged := unflagged_alarms(detection, evidence):
                    out.events.append({"t_h": entry["t_h"], "event": "evidence_alarm",
                                       "elements": unflagged})  # fmt: skip
            else:
                entry["error"] = detection.error
            entry["flagged"] = detection.flagged
            if planner is not None and (
                filed := planner.after_analysis(loop, window, detection, decision.to_seq)
            ):
                entry["plan"] = filed["plan_id"]
            if update is not None and update.result is not None and update.result.elements:
                proposal = _file(out, loop.version, entry["t_h"], update.result.elements)
                entry["proposal"] = proposal["id"]
            out.timeline.append(entry)
            if progress is not None:
                progress(_line(entry))
            wanted = approve == "all" or (approve == "first" and not approved)
            if proposal is not None and proposal["outcome"] == "pending" and wanted:
                _approve(loop, schedule, proposal, plant, out)
                approved += 1
    if planner is not None:
        out.plans = planner.entries()
    out.wall_s = time.perf_counter() - t0
    return out


def _planner(
    config: Config, analysis: Analysis, loop: LiveLoop, plant: str, approve: str
) -> ReplayPlanner:
    """The replay's planner, its executor put in ``loop``'s controller."""
    planner = ReplayPlanner(
        config,
        lambda w: detector_bounds(analysis.detect(w)),
        plant=plant,
        approve=approve != "none",
    )
    planner.attach(loop)
    return planner


def _file(out: ReplayResult, version: int, t_h: float, elements: Any) -> dict[str, Any]:
    """File a proposal, or refresh the pending one for the same elements and model version
    (as the daemon's store does: one pending proposal per flagged set and version)."""
    names = sorted(elements)
    estimates = {n: e.as_dict() for n, e in elements.items()}
    for p in out.proposals:
        if p["base_version"] == version and p["elements"] == names and p["outcome"] == "pending":
            p.update(estimates=estimates, refreshed_t_h=t_h, refreshed=p["refreshed"] + 1)
            return p
    proposal = {
        "id": f"r{len(out.proposals) + 1}",
        "t_h": t_h,
        "base_version": version,
        "elements": names,
        "estimates": estimates,
        "outcome": "pending",
        "refreshed": 0,
    }
    out.proposals.append(proposal)
    return proposal


def _approve(
    loop: LiveLoop, schedule: PlantSchedule, proposal: dict[str, Any], plant: str, out: ReplayResult
) -> None:
    """The controller's side of an approval: check it, redesign, and the model in force moves."""
    base = loop.model
    elements = {n: ElementParams(e.k, e.a, e.th) for n, e in base.items()}
    for n, est in proposal["estimates"].items():
        elements[n] = ElementParams(float(est["k"]), float(est["a"]), float(est["th"]))
    msg = ApprovedModel(1, plant, proposal["id"], "replay (auto-approve)", loop.version, elements)
    refused = loop.check(msg)
    if refused is not None:
        proposal["outcome"] = f"refused by the controller: {refused}"
        return
    version = loop.apply(msg)
    proposal["outcome"] = (
        f"applied: model v{loop.version} from {version.active_from_seq * loop.sample_time_h:.2f} h"
    )
    op = loop.op
    schedule.set_model(ModelInForce(loop.model, version.active_from_seq, op.u0, op.y0))
    out.versions.append(
        {"version": loop.version, "from_t_h": version.active_from_seq * loop.sample_time_h,
         "proposal": proposal["id"]}
    )  # fmt: skip


def _line(entry: dict[str, Any]) -> str:
    """One analysis as a line: span, model, the window's and the evidence's findings."""
    ev = entry.get("evidence", {})
    found = [n for n, v in ev.items() if v == "mismatch"]
    unsure = [n for n, v in ev.items() if v == "inconclusive"]
    text = (
        f"{entry['from_t_h']:6.2f}-{entry['t_h']:6.2f} h v{entry['model_version']}: "
        f"window flags {', '.join(entry['window_flagged']) or 'nothing'}; evidence: "
        f"mismatch {', '.join(found) or '-'}, inconclusive {', '.join(unsure) or '-'}"
    )
    if "error" in entry:
        text += f"; error {entry['error']}"
    if "proposal" in entry:
        text += f"; proposal {entry['proposal']} ({', '.join(entry.get('flagged', []))})"
    return text
