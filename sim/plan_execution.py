"""The controller's side of excitation plans: admit, run, watch, stop.

:class:`PlanExecutor` sits in the controller (:class:`~sim.live.LiveLoop` calls it
every sample). It runs a plan only from a bundle it verified itself
(:func:`~monitor.plans.signing.open_plan_bundle`: the monitor's signature on the plan,
an approval key's on the decision over those exact bytes), for this plant and the model
in force, never twice, one at a time. While a plan runs it replaces the set-points the
plan names; it stops the plan (set-points back to the routine ones) when a measured CV
comes within half the plan's margin of a limit, when a signed cancellation arrives, or
at the plan's end. Every decision is an event (``events``), refusals included.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from monitor.plans.signing import open_plan_bundle
from monitor.plans.types import Plan
from monitor.wire.approvals import ApprovalRejected
from monitor.wire.signing import Trust
from sim.limits import MAX_DURATION_H
from sim.operating_point import OperatingPoint

__all__ = ["PlanExecutor", "PlanRun"]

FloatArray = NDArray[np.float64]


@dataclass
class PlanRun:
    """One admitted plan: when it started, and how it ended (``None`` while running)."""

    plan: Plan
    approver: str
    start_seq: int
    end_seq: int
    outcome: str | None = None
    stopped_seq: int | None = None
    reason: str = ""
    offsets: dict[int, list[tuple[int, float]]] = field(default_factory=dict)


class PlanExecutor:
    """Runs signed, approved plans inside the controller (module docstring)."""

    def __init__(
        self, trust: Trust, *, plant: str, sample_time_h: float, op: OperatingPoint,
        cv_names: tuple[str, ...] = ("PSE", "LOAD", "SLEV"),
    ) -> None:  # fmt: skip
        self.trust = trust
        self.plant = plant
        self.T = sample_time_h
        self.op = op
        self.cv_names = cv_names
        self.active: PlanRun | None = None
        self.runs: list[PlanRun] = []
        self.seen: set[str] = set()
        self.events: list[dict[str, Any]] = []

    def _event(self, seq: int, plan_id: str | None, what: str, reason: str = "") -> None:
        self.events.append({"seq": seq, "plan_id": plan_id, "event": what, "reason": reason})

    def _content(self, plan: Plan, version: int) -> str | None:
        if plan.plant != self.plant:
            return f"wrong_plant: plan for {plan.plant!r}, this controller runs {self.plant!r}"
        if plan.base_version != version:
            return f"stale: plan computed on model v{plan.base_version}, v{version} in force"
        if not 0 < plan.duration_h <= MAX_DURATION_H:
            return f"duration: {plan.duration_h:g} h outside (0, {MAX_DURATION_H:g}]"
        for s in plan.steps:
            if s.variable not in self.cv_names:
                return f"variable: {s.variable!r} is not a CV of this controller"
            i = self.cv_names.index(s.variable)
            lo, hi = self.op.y_min[i], self.op.y_max[i]
            if not lo <= s.value <= hi or not 0 <= s.at_h < plan.duration_h:
                return f"limits: {s.variable} -> {s.value:g} at {s.at_h:g} h outside the limits"
        return None

    def receive(
        self, raw: bytes, *, seq: int, version: int, now: float | None = None
    ) -> str | None:
        """Take a plan bundle at sample ``seq``; why it was refused, or ``None``."""
        try:
            v = open_plan_bundle(raw, self.trust, now)
        except ApprovalRejected as err:
            self._event(seq, None, "refused", str(err))
            return str(err)
        plan = v.plan
        if v.decision == "cancel":
            if self.active is not None and self.active.plan.plan_id == plan.plan_id:
                self._stop(seq, "cancelled", f"cancelled by {v.approver}")
            else:
                self._event(seq, plan.plan_id, "cancelled", f"cancelled by {v.approver}")
            self.seen.add(plan.plan_id)
            return None
        why = self._content(plan, version)
        if why is None and plan.plan_id in self.seen:
            why = f"replay: plan {plan.plan_id} was already run or cancelled"
        if why is None and self.active is not None:
            why = f"busy: plan {self.active.plan.plan_id} is running"
        if why is not None:
            self._event(seq, plan.plan_id, "refused", why)
            return why
        self.seen.add(plan.plan_id)
        start = max(seq, round(plan.start_h / self.T))
        n = round(plan.duration_h / self.T)
        run = PlanRun(plan, v.approver, start, start + n)
        for s in plan.steps:
            run.offsets.setdefault(start + round(s.at_h / self.T), []).append(
                (self.cv_names.index(s.variable), s.value)
            )
        self.active = run
        self.runs.append(run)
        self._event(seq, plan.plan_id, "admitted", f"from sample {start} to {start + n}")
        return None

    def _stop(self, seq: int, outcome: str, reason: str) -> None:
        run = self.active
        if run is None:
            return
        run.outcome, run.stopped_seq, run.reason = outcome, seq, reason
        self.active = None
        self._event(seq, run.plan.plan_id, outcome, reason)

    def cancel(self, seq: int, reason: str = "cancelled") -> None:
        """Stop the running plan (the controller's own decision, e.g. an operator's)."""
        self._stop(seq, "cancelled", reason)

    def watch(self, seq: int, y: FloatArray) -> None:
        """Check measured CVs ``y`` at ``seq``: stop at a margin breach or the plan's end."""
        run = self.active
        if run is None or seq < run.start_seq:
            return
        if seq >= run.end_seq:
            self._stop(seq, "completed", "")
            return
        for i, cv in enumerate(self.cv_names):
            half = 0.5 * run.plan.margins.get(cv, 0.0)
            lo, hi = self.op.y_min[i] + half, self.op.y_max[i] - half
            if not lo <= y[i] <= hi:
                self._stop(
                    seq, "stopped", f"margin: {cv} = {y[i]:.4g} outside [{lo:.4g}, {hi:.4g}]"
                )
                return

    def setpoints(self, seq: int, routine: FloatArray) -> FloatArray:
        """The set-points at ``seq``: the running plan's where it names a CV, else routine."""
        run = self.active
        if run is None or seq < run.start_seq:
            return routine
        r = np.array(routine, dtype=float)
        for at in sorted(k for k in run.offsets if k <= seq):
            for i, value in run.offsets[at]:
                r[i] = value
        return r
