"""A scenario with an excitation plan, offline: detect, plan, approve, execute, detect.

:func:`run_with_plan` is the daemon's plan logic in plant time with no Zenoh: the
scenario runs in the controller loop :class:`~sim.live.LiveLoop` (the same plant, MPC
and plan executor ``mpm sim`` runs) for its duration; the configured detector judges the
last window; the planner proposes a test for the elements left inconclusive; the plan
is signed by a monitor key and approved by an approval key (both generated for the run
unless given) and handed to the controller's executor, which verifies it itself; after
the plan the detector judges the window ending at the plan's end. ``mpm replay`` calls
it for its ``"plans"`` entries.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from typing import Any

import numpy as np
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from monitor.analysis import Analysis, DetectionOutcome, build_analysis
from monitor.config import Config
from monitor.plans.registry import DEFAULT_PLANNER, build_planner
from monitor.plans.signing import plan_bundle, sign_plan, sign_plan_approval
from monitor.plans.types import Plan, PlanRequest, power_from_bound
from monitor.window import Window
from monitor.wire.signing import Signer, Trust
from sim.live import LiveLoop
from sim.lti import ElementState
from sim.plan_execution import PlanExecutor
from sim.scenario import Scenario

__all__ = [
    "UNSETTLED",
    "PlanOutcome",
    "detector_bounds",
    "inconclusive_elements",
    "loop_window",
    "run_with_plan",
]

UNSETTLED = ("inconclusive", "insufficient_excitation")
"""Verdicts a plan is meant to settle."""


@dataclass(frozen=True)
class PlanOutcome:
    """What a run with a plan showed (``plan`` is ``None`` when none was needed or found)."""

    before: DetectionOutcome | None
    plan: Plan | None
    refusal: str | None
    outcome: str | None
    after: DetectionOutcome | None
    reported_bound: dict[str, float | None]
    reported_power: dict[str, float]
    y: np.ndarray
    t_h: np.ndarray
    plan_span: tuple[int, int] | None
    events: tuple[dict[str, Any], ...] = ()

    def as_dict(self) -> dict[str, Any]:
        """The ``"plans"`` entry of ``mpm replay --json``."""
        last = self.after or self.before
        flagged = last.flagged if last is not None else []
        return {
            "plan": None if self.plan is None else _summary(self.plan),
            "refusal": self.refusal,
            "outcome": self.outcome,
            "flagged_before": self.before.flagged if self.before is not None else [],
            "flagged_after": flagged,
            "reported_bound": self.reported_bound,
            "reported_power": self.reported_power,
        }


def _summary(plan: Plan) -> dict[str, Any]:
    d = plan.as_dict()
    d.pop("predicted_t_h")
    d.pop("predicted_y")
    return d


def inconclusive_elements(detection: DetectionOutcome) -> tuple[str, ...]:
    """The elements a detection left unsettled (:data:`UNSETTLED`), in model order."""
    if detection.result is None:
        return ()
    return tuple(n for n, v in detection.result.elements.items() if v.verdict in UNSETTLED)


def loop_window(loop: LiveLoop, start: int, stop: int) -> Window:
    """Samples ``start:stop`` the loop recorded, as a window on its model in force (the
    run started at rest at the operating point)."""
    rec = loop.record
    whole = Window(
        t_h=np.arange(stop, dtype=float) * loop.sample_time_h,
        u=rec.u[:stop],
        y=rec.y[:stop],
        r=rec.r[:stop],
        model=loop.model,
        initial_state=ElementState.zeros(loop.model),
        u0=loop.op.u0,
        y0=loop.op.y0,
    )
    return whole if start == 0 else whole.slice(start, stop)


def detector_bounds(detection: DetectionOutcome) -> dict[str, float | None]:
    """The bound the detection reports per element (``None`` where it judged none): what
    a planner's ``bound_of`` returns (``lambda w: detector_bounds(analysis.detect(w))``)."""
    if detection.result is None:
        return {}
    return {n: v.bound for n, v in detection.result.elements.items()}


def run_with_plan(
    scenario: Scenario,
    config: Config,
    *,
    seed: int | None = None,
    noise_scale: float = 1.0,
    plant: str = "mill",
    planner: str = DEFAULT_PLANNER,
    planner_options: dict[str, Any] | None = None,
    analysis: Analysis | None = None,
    monitor: Signer | None = None,
    approver: Signer | None = None,
    approve: bool = True,
    plan: Plan | None = None,
    recording: Any = None,
) -> PlanOutcome:
    """Run ``scenario``, plan for what it leaves inconclusive, execute the plan if
    ``approve``, and judge the plan's window. ``plan`` runs a given plan instead of
    asking the planner (e.g. noise-free, with ``noise_scale = 0``); the windows are
    then not judged (``before`` and ``after`` are ``None``). With ``recording`` (a Rerun
    recording stream) the plan's predicted and actual CVs are logged under ``plant``."""
    analysis = analysis or build_analysis(config.analysis, source=config.source)
    monitor = monitor or Signer(Ed25519PrivateKey.generate(), "monitor", "replay-monitor")
    approver = approver or Signer(Ed25519PrivateKey.generate(), "approval", "replay-approver")
    loop = LiveLoop(scenario, config.controller, plant=plant, seed=seed, noise_scale=noise_scale)
    executor = PlanExecutor(
        Trust([monitor.trusted(), approver.trusted()]),
        plant=plant, sample_time_h=loop.sample_time_h, op=loop.op,
        cv_names=tuple(loop.model.cv_names),
    )  # fmt: skip
    loop.plans = executor
    T = loop.sample_time_h
    n_window = round(config.monitor.window_h / T)
    n_first = round(scenario.duration_h / T)
    for _ in range(n_first):
        loop.step()
    judge = plan is None
    first = loop_window(loop, max(0, n_first - n_window), n_first)
    before = analysis.detect(first) if judge else None
    unsettled = inconclusive_elements(before) if before is not None else ()
    if plan is None and before is not None and unsettled:
        verdicts = before.result.elements.values() if before.result else ()
        threshold = next((v.threshold for v in verdicts if v.threshold is not None), 0.1)
        request = PlanRequest(
            plant=plant,
            window=first,
            inconclusive=unsettled,
            limits=loop.op,
            controller=config.controller,
            bound_of=lambda w: detector_bounds(analysis.detect(w)),
            threshold=threshold,
            start_h=n_first * T,
        )
        plan = build_planner(planner, planner_options).plan(request)
    if plan is None:
        y = loop.record.y[: loop.record.n].copy()
        return PlanOutcome(before, None, None, None, None, {}, {}, y, np.arange(len(y)) * T, None)
    refusal = None
    if approve:
        envelope = sign_plan(monitor, plan)
        body = _body(envelope)
        bundle = plan_bundle(envelope, sign_plan_approval(approver, body, approver="replay"))
        refusal = executor.receive(bundle, seq=loop.n, version=loop.version)
    if refusal is not None or not approve:
        y = loop.record.y[: loop.record.n].copy()
        return PlanOutcome(
            before, plan, refusal, "refused" if refusal else "not approved", None, {}, {}, y,
            np.arange(len(y)) * T, None,
        )  # fmt: skip
    run = executor.runs[-1]
    while executor.active is not None or loop.n <= run.end_seq:
        loop.step()
    stop = run.end_seq
    after = analysis.detect(loop_window(loop, max(0, stop - n_window), stop)) if judge else None
    bounds = detector_bounds(after) if after is not None else {}
    reported = {e: bounds.get(e) for e in plan.elements}
    y = loop.record.y[: loop.record.n].copy()
    reported_power = {e: power_from_bound(b, plan.threshold) for e, b in reported.items()}
    if recording is not None:
        from monitor.review.plans import log_plan

        span = slice(run.start_seq, run.end_seq)
        t_h = np.arange(len(y), dtype=np.float64) * T
        log_plan(recording, plant, plan, t_h[span], y[span], run.outcome, reported_power)
    return PlanOutcome(
        before,
        plan,
        None,
        run.outcome,
        after,
        reported,
        reported_power,
        y,
        np.arange(len(y)) * T,
        (run.start_seq, run.end_seq),
        tuple(executor.events),
    )


def _body(envelope: bytes) -> bytes:
    return base64.b64decode(json.loads(envelope)["body"])
