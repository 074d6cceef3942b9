"""What the daemon does with a finished analysis: the verdict, the proposal, the approval.

A verdict is stored, published and handed to the sinks; a finding with an update
files a proposal, or refreshes the pending one for the same flagged set; with
``--auto-approve`` (the demo) the first proposal is approved and published on
``model/approved``.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import zenoh

from monitor.analysis import DetectionOutcome, UpdateOutcome
from monitor.gate import approval as gate
from monitor.runtime.plant import LivePlant
from monitor.runtime.scheduler import gate_verdicts
from monitor.runtime.sinks import Sink
from monitor.runtime.workers import Task
from monitor.store.database import Proposal, Store, StoreError
from monitor.wire.payload import ApprovedModel, ElementParams, encode_approved
from monitor.wire.transport import keys
from sim.model_messages import message_operating_point

__all__ = ["Results", "approved_message", "put_approved"]


class Results:
    """The :class:`~monitor.runtime.daemon.Daemon`'s handling of results (a mixin)."""

    if TYPE_CHECKING:
        session: zenoh.Session
        prefix: str
        store: Store
        plants: dict[str, LivePlant]
        sinks: list[Sink]
        auto_approve: bool
        auto_approved: bool
        approver: str

        def _emit(self, plant: str, event: dict[str, Any], key: str | None = None) -> None: ...

    def _finished(
        self, task: Task, detection: DetectionOutcome, update: UpdateOutcome | None
    ) -> None:
        plant = self.plants[task.plant]
        d = task.decision
        T = task.model.sample_time_h
        verdict: dict[str, Any] = {
            "schema": 1,
            "plant": plant.id,
            "status": "analysed" if detection.result is not None else "error",
            "model_version": task.model.version,
            "window": {
                "from_seq": d.from_seq,
                "to_seq": d.to_seq,
                "from_t_h": d.from_seq * T,
                "to_t_h": d.to_seq * T,
                "span": d.reason,
            },
            "t_h": d.to_seq * T,
            "last_move_seq": d.last_move_seq,
            "detector": detection.detector,
            "analysis_s": detection.seconds + (update.seconds if update else 0.0),
            "flagged": detection.flagged,
            "proposal_id": None,
        }
        if detection.result is not None:
            verdict["excitation_ok"] = detection.excitation_ok
            verdict["elements"] = gate_verdicts(detection.result)
        else:
            verdict["error"] = detection.error
        proposal = self._propose(plant, task, detection, update)
        if proposal is not None:
            verdict["proposal_id"] = proposal.id
        plant.analyses += 1
        plant.last_verdict = verdict
        plant.resume_analysed = max(plant.resume_analysed, d.to_seq)
        self.store.record_verdict(plant.id, verdict)
        assert plant.streams is not None
        self.store.save_resume(plant.id, plant.streams.sealed, plant.resume_analysed)
        self.session.put(keys(self.prefix, plant.id).verdict, json.dumps(verdict).encode())
        for sink in self.sinks:
            sink.analysis(plant.id, verdict)
            detail = getattr(sink, "analysis_detail", None)  # the Rerun sink's richer view
            if detail is not None:
                detail(plant.id, verdict, task.window, detection, update)
        if proposal is not None and self.auto_approve and not self.auto_approved:
            self._auto_approve(plant, proposal)

    def _propose(
        self,
        plant: LivePlant,
        task: Task,
        detection: DetectionOutcome,
        update: UpdateOutcome | None,
    ) -> Proposal | None:
        if update is None or update.result is None or not update.result.elements:
            return None
        op = message_operating_point(task.model)
        base = {
            "model": task.window.model.as_dict(),
            "operating_point": {
                k: getattr(op, k).tolist() for k in ("u0", "u_min", "u_max", "y0", "y_min", "y_max")
            },
        }
        proposal, created = self.store.upsert_proposal(
            plant=plant.id,
            base_version=task.model.version,
            flagged=detection.flagged,
            window=(task.decision.from_seq, task.decision.to_seq),
            t_h=task.decision.to_seq * task.model.sample_time_h,
            elements={n: e.as_dict() for n, e in update.result.elements.items()},
            base_model=base,
            detection=detection.as_dict(),
            update=update.as_dict(),
        )
        body = {"event": "proposal", "created": created, **proposal.as_dict()}
        self._emit(plant.id, body, keys(self.prefix, plant.id).proposal)
        return proposal

    def _auto_approve(self, plant: LivePlant, proposal: Proposal) -> None:
        try:
            gate.approve(
                self.store,
                proposal.id,
                who=f"{self.approver} (auto-approve)",
                note="mpm monitor --auto-approve",
                publish=self.publish_approved,
            )
        except StoreError as err:
            self._emit(plant.id, {"event": "auto_approve_refused", "reason": str(err)})
            return
        self.auto_approved = True
        self._emit(plant.id, {"event": "approved", "proposal_id": proposal.id, "auto": True})

    def publish_approved(self, proposal: Proposal, who: str, note: str) -> None:
        """Put the ApprovedModel of ``proposal`` on ``<prefix>/<plant>/model/approved``."""
        put_approved(self.session, self.prefix, proposal, who, note)


def approved_message(proposal: Proposal, who: str, note: str) -> ApprovedModel:
    """The ApprovedModel the controller receives for ``proposal`` (all nine elements)."""
    return ApprovedModel(
        schema=1,
        plant=proposal.plant,
        proposal_id=proposal.id,
        approver=who,
        base_version=proposal.base_version,
        elements={n: ElementParams(**p) for n, p in gate.approved_elements(proposal).items()},
        note=note,
    )


def put_approved(
    session: zenoh.Session, prefix: str, proposal: Proposal, who: str, note: str
) -> None:
    session.put(
        keys(prefix, proposal.plant).approved,
        encode_approved(approved_message(proposal, who, note)),
    )
