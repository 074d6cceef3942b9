"""What the daemon does with a finished analysis: the verdict, the proposal, the approval.

A verdict is stored, published and handed to the sinks; a finding with an update
files a proposal, or refreshes the pending one for the same flagged set, and signs it
with the monitor's key (the envelope kept in the store for the gate); with
``--auto-approve`` (the demo) the first proposal is approved through the gate, signed
with the approval key, and published on ``model/approved``. Every write goes through
the :class:`~monitor.store.outbox.Outbox`: while the store cannot take it, the verdict
and the proposal wait in memory and are written later (the proposal's id is its
natural key's, so the verdict names it at once). An analysis whose rows turned out to
hold a conflict while it ran is withdrawn, not published.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from monitor.analysis import DetectionOutcome, UpdateOutcome
from monitor.evidence import EvidenceLedger
from monitor.evidence.gate import confirm, unflagged_alarms
from monitor.gate import approval as gate
from monitor.runtime.plant import LivePlant
from monitor.runtime.scheduler import gate_verdicts
from monitor.runtime.sinks import Reporter
from monitor.runtime.workers import Task
from monitor.store.database import Proposal, Store, StoreError, proposal_id
from monitor.store.outbox import Outbox
from monitor.wire.signing import Signer, Trust
from monitor.wire.transport import keys
from sim.model_messages import message_operating_point

__all__ = ["Results", "Signing"]


@dataclass(frozen=True)
class Signing:
    """The monitor's keys and the controller's limits, for proposals and auto-approval.

    ``approver_key`` is called only when the daemon auto-approves (the demo).
    """

    monitor: Signer
    trust: Trust
    approver_key: Callable[[], Signer]
    max_change_factor: float
    horizon_steps: int | None = None  # the controller's prediction horizon, samples


class Results:
    """Turns finished analyses into verdicts and proposals: stored, published, reported.

    Parameters
    ----------
    session : the daemon's Zenoh session (verdicts, proposals, approvals).
    prefix : first chunk of every key.
    store : where verdicts, proposals and resume positions are written.
    report : the sinks and the bus.
    approver : who the daemon approves as with ``auto_approve``.
    auto_approve : approve the first proposal (the demo).
    signing : the monitor's signing key and what auto-approval needs (default: this
        user's key directory, see :mod:`monitor.operations.keys`).
    outbox : the store's writes, kept while it cannot take them (default: its own).
    evidence : the evidence across windows (:mod:`monitor.evidence`); a proposal names
        only the flagged elements it confirms (default: a ledger with the default
        false-alarm budget).
    """

    def __init__(
        self,
        session: zenoh.Session,
        prefix: str,
        store: Store,
        report: Reporter,
        *,
        approver: str,
        auto_approve: bool = False,
        signing: Signing | None = None,
        outbox: Outbox | None = None,
        evidence: EvidenceLedger | None = None,
    ) -> None:
        if signing is None:
            from monitor.operations.keys import signer_for, trust_for
            from monitor.wire.transport import ZenohSettings

            z = ZenohSettings(prefix=prefix)
            signing = Signing(
                signer_for(z, "monitor"), trust_for(z), lambda: signer_for(z, "approval"), 10.0
            )
        self.signing = signing
        self.session = session
        self.outbox = outbox or Outbox(store)
        self._to_approve: list[tuple[LivePlant, Proposal]] = []
        self.prefix = prefix
        self.store = store
        self.report = report
        self.approver = approver
        self.auto_approve = auto_approve
        self.auto_approved = False
        self.evidence = evidence or EvidenceLedger()

    def finished(
        self,
        plant: LivePlant,
        task: Task,
        detection: DetectionOutcome,
        update: UpdateOutcome | None,
    ) -> None:
        """Store, publish and report the verdict of ``task``; file its proposal if any."""
        d = task.decision
        T = task.model.sample_time_h
        first = round(float(task.window.t_h[0]) / T) if task.window.n_samples else d.from_seq
        if plant.poisoned(first, d.to_seq):
            self.report.event(
                plant.id,
                {
                    "event": "analysis_withdrawn",
                    "from_seq": d.from_seq,
                    "to_seq": d.to_seq,
                    "reason": "its rows hold conflicting samples found while it ran",
                },
            )
            return
        evidence = {}
        if detection.result is not None:
            span = (d.from_seq, d.to_seq)
            evidence = self.evidence.add(plant.id, task.model.version, T, span, detection.result)
            detection, update = confirm(detection, update, evidence)
        verdict: dict[str, Any] = {
            "schema": 1,
            "plant": plant.id,
            "run_id": plant.run_id,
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
            verdict["evidence"] = {n: e.as_dict() for n, e in evidence.items()}
            if unflagged := unflagged_alarms(detection, evidence):
                self.report.event(plant.id, {"event": "evidence_alarm", "elements": unflagged})
        else:
            verdict["error"] = detection.error
        verdict["proposal_id"] = self._propose(plant, task, detection, update)
        plant.analyses += 1
        plant.last_verdict = verdict
        plant.resume_analysed = max(plant.resume_analysed, d.to_seq)
        plant.published.append((first, d.to_seq, task.model.version, verdict["proposal_id"]))
        run = plant.run_id
        self.outbox.write("verdict", lambda s: s.record_verdict(plant.id, verdict, run))
        assert plant.streams is not None
        sealed, analysed = plant.streams.sealed, plant.resume_analysed
        self.outbox.write(
            "resume",
            lambda s: s.save_resume(plant.id, sealed, analysed, run),
            key=f"resume/{plant.id}",
        )
        self.session.put(keys(self.prefix, plant.id).verdict, json.dumps(verdict).encode())
        self.report.analysis(plant.id, verdict, task.window, detection, update)
        self.approve_filed()

    def approve_filed(self) -> None:
        """With ``auto_approve``: approve the first proposal once it is in the store."""
        todo, self._to_approve = self._to_approve, []
        for plant, proposal in todo:
            if self.auto_approve and not self.auto_approved:
                self._auto_approve(plant, proposal)

    def _propose(
        self,
        plant: LivePlant,
        task: Task,
        detection: DetectionOutcome,
        update: UpdateOutcome | None,
    ) -> str | None:
        """File the finding (now, or once the store takes it), signed; its proposal id."""
        if update is None or update.result is None or not update.result.elements:
            return None
        op = message_operating_point(task.model)
        base = {
            "model": task.window.model.as_dict(),
            "operating_point": {
                k: getattr(op, k).tolist() for k in ("u0", "u_min", "u_max", "y0", "y_min", "y_max")
            },
        }
        finding: dict[str, Any] = {
            "plant": plant.id,
            "base_version": task.model.version,
            "flagged": detection.flagged,
            "window": (task.decision.from_seq, task.decision.to_seq),
            "t_h": task.decision.to_seq * task.model.sample_time_h,
            "elements": {n: e.as_dict() for n, e in update.result.elements.items()},
            "base_model": base,
            "detection": detection.as_dict(),
            "update": update.as_dict(),
            "run_id": plant.run_id,
        }
        evidence = json.dumps(detection.as_dict(), sort_keys=True, default=str).encode()
        signer, run = self.signing.monitor, task.model.run_id

        def file_and_sign(store: Store) -> tuple[Proposal, bool]:
            proposal, created = store.upsert_proposal(**finding)
            if proposal.state == "pending":  # signed as filed or refreshed, for the gate
                gate.seal_proposal(store, proposal, signer, evidence, run)
            return proposal, created

        def filed(result: tuple[Proposal, bool]) -> None:
            proposal, created = result
            body = {"event": "proposal", "created": created, **proposal.as_dict()}
            self.report.event(plant.id, body, keys(self.prefix, plant.id).proposal)
            self._to_approve.append((plant, proposal))

        self.outbox.write("proposal", file_and_sign, filed)
        return proposal_id(plant.id, task.model.version, detection.flagged, plant.run_id)

    def _auto_approve(self, plant: LivePlant, proposal: Proposal) -> None:
        sg = self.signing
        try:
            gate.approve(
                self.store,
                proposal.id,
                who=f"{self.approver} (auto-approve)",
                note="mpm monitor --auto-approve",
                signer=sg.approver_key(),
                trust=sg.trust,
                max_change_factor=sg.max_change_factor,
                horizon_steps=sg.horizon_steps,
                publish=self.publish_approved,
            )
        except StoreError as err:
            self.report.event(plant.id, {"event": "auto_approve_refused", "reason": str(err)})
            return
        self.auto_approved = True
        self.report.event(plant.id, {"event": "approved", "proposal_id": proposal.id, "auto": True})

    def publish_approved(self, proposal: Proposal, bundle: bytes) -> None:
        """Put the signed approval bundle on ``<prefix>/<plant>/model/approved``."""
        self.session.put(keys(self.prefix, proposal.plant).approved, bundle)
