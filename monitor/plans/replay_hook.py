"""Excitation plans inside ``mpm replay``: planner, auto-approval, the controller's run.

:class:`ReplayPlanner` is what a replay of the daemon's logic calls: :meth:`attach`
puts the plan executor in the replay's controller loop (:class:`~sim.live.LiveLoop`);
:meth:`after_analysis`, called with each analysed window and its detection, proposes a
plan when the detection flags nothing and leaves elements unsettled (one plan per model
version and element set, none while one runs), signs it with a monitor key, approves it
with an approval key (both made for the replay) and hands the bundle to the executor,
which verifies it as the live controller does; a later window that covers the plan's
span records the bounds and powers the detector then reports. :meth:`entries` are the
``"plans"`` of ``mpm replay --json``.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping
from typing import Any

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from monitor.analysis import DetectionOutcome
from monitor.config import Config
from monitor.plans.offline import UNSETTLED
from monitor.plans.registry import DEFAULT_PLANNER, build_planner
from monitor.plans.signing import plan_bundle, sign_plan, sign_plan_approval
from monitor.plans.types import PlanRequest, power_from_bound
from monitor.window import Window
from monitor.wire.signing import Signer, Trust
from sim.live import LiveLoop
from sim.plan_execution import PlanExecutor

__all__ = ["ReplayPlanner"]


class ReplayPlanner:
    """Plans for a replay (module docstring). ``approve=False`` files plans unapproved."""

    def __init__(
        self,
        config: Config,
        bound_of: Any,
        *,
        plant: str = "mill",
        planner: str = DEFAULT_PLANNER,
        options: Mapping[str, Any] | None = None,
        approve: bool = True,
    ) -> None:
        self.config = config
        self.bound_of = bound_of
        self.plant = plant
        self.planner = build_planner(planner, options)
        self.approve = approve
        self.monitor = Signer(Ed25519PrivateKey.generate(), "monitor", "replay-monitor")
        self.approver = Signer(Ed25519PrivateKey.generate(), "approval", "replay-approver")
        self.executor: PlanExecutor | None = None
        self._entries: list[dict[str, Any]] = []
        self._tried: set[tuple[int, tuple[str, ...]]] = set()

    def attach(self, loop: LiveLoop) -> None:
        """Give ``loop``'s controller the plan executor (trusting this replay's keys)."""
        self.executor = PlanExecutor(
            Trust([self.monitor.trusted(), self.approver.trusted()]),
            plant=self.plant,
            sample_time_h=loop.sample_time_h,
            op=loop.op,
            cv_names=tuple(loop.model.cv_names),
        )
        loop.plans = self.executor

    def after_analysis(
        self, loop: LiveLoop, window: Window, detection: DetectionOutcome, to_seq: int
    ) -> dict[str, Any] | None:
        """Record what a window ending at ``to_seq`` shows of finished plans; propose,
        approve and hand over a new plan if it is called for. Returns the new entry."""
        assert self.executor is not None, "attach() first"
        self._report(detection, to_seq)
        if detection.result is None or detection.flagged or self.executor.active is not None:
            return None
        unsettled = tuple(n for n, v in detection.result.elements.items() if v.verdict in UNSETTLED)
        key = (loop.version, unsettled)
        if not unsettled or key in self._tried:
            return None
        self._tried.add(key)
        verdicts = detection.result.elements.values()
        threshold = next((v.threshold for v in verdicts if v.threshold is not None), 0.1)
        plan = self.planner.plan(
            PlanRequest(
                plant=self.plant,
                window=window,
                inconclusive=unsettled,
                limits=loop.op,
                controller=self.config.controller,
                bound_of=self.bound_of,
                threshold=threshold,
                start_h=loop.n * loop.sample_time_h,
            )
        )
        if plan is None:
            return None
        entry: dict[str, Any] = {**plan.as_dict(), "outcome": "proposed"}
        entry.pop("predicted_t_h")
        entry.pop("predicted_y")
        if self.approve:
            envelope = sign_plan(self.monitor, plan)
            body = base64.b64decode(json.loads(envelope)["body"])
            approval = sign_plan_approval(self.approver, body, approver="replay (auto-approve)")
            why = self.executor.receive(
                plan_bundle(envelope, approval), seq=loop.n, version=loop.version
            )
            entry["outcome"] = "admitted" if why is None else f"refused: {why}"
            if why is None:
                run = self.executor.runs[-1]
                entry["span_seq"] = [run.start_seq, run.end_seq]
                entry["_run"] = run
        self._entries.append(entry)
        return entry

    def _report(self, detection: DetectionOutcome, to_seq: int) -> None:
        for entry in self._entries:
            run = entry.get("_run")
            if run is None or "reported_bound" in entry or to_seq < run.end_seq:
                continue
            entry["outcome"] = run.outcome or "completed"  # ended at to_seq, not yet marked
            if detection.result is None:
                continue
            bounds = {e: detection.result.elements[e].bound for e in entry["elements"]}
            entry["reported_bound"] = bounds
            entry["reported_power"] = {
                e: power_from_bound(b, entry["threshold"]) for e, b in bounds.items()
            }
            entry["flagged_after"] = detection.flagged

    def entries(self) -> list[dict[str, Any]]:
        """Every plan with its outcome (JSON-ready)."""
        out = []
        for entry in self._entries:
            e = {k: v for k, v in entry.items() if k != "_run"}
            run = entry.get("_run")
            if run is not None and "reported_bound" not in entry:
                e["outcome"] = run.outcome or "running"
            out.append(e)
        return out
