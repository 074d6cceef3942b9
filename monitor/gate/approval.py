"""The engineer's gate: approve or reject a proposal; what approving would change.

Only :func:`approve` builds the message the controller listens to, and only after the
guarded transition ``pending -> approved`` committed; a proposal computed against a
model that is no longer in force is marked stale and refused, a rejected one cannot
be approved. Before that transition it signs the approval over the monitor's signed
proposal and runs on the result what the controller will run (size and note limits,
both signatures and their roles, the plausibility bound, the structural checks), so
an approval the controller would refuse is refused here and the proposal stays
pending with the reason in its audit trail. ``mpm approve`` and the daemon's
``--auto-approve`` both call it.

:func:`predicted_effect` answers "what would approving do to the LOAD step?": the
noise-free closed-loop LOAD step (0.45 -> 0.50 at 1 h) of the controller *redesigned
with the proposed model*, and of the *current* controller, both run on the proposed
model as the plant: the improvement the proposal promises if it is right.
"""

from __future__ import annotations

import dataclasses
import getpass
import hashlib
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from monitor.store.database import Proposal, Store, StoreError
from monitor.store.signatures import proposal_envelope, save_proposal_envelope
from monitor.wire.approvals import (
    ApprovalRejected,
    bundle,
    open_bundle,
    open_proposal,
    sign_approval,
    sign_proposal,
)
from monitor.wire.payload import ApprovedModel, ElementParams
from monitor.wire.signing import Signer, Trust
from sim.model import Element, ModelMatrix
from sim.operating_point import OperatingPoint

__all__ = [
    "approve",
    "approved_elements",
    "approved_message",
    "approver_identity",
    "operating_point_from",
    "predicted_effect",
    "reject",
    "seal_proposal",
    "signed_bundle",
]


def approver_identity(configured: str = "") -> str:
    """Who approves: the configured name, else the OS user."""
    if configured:
        return configured
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return os.environ.get("USER", "unknown")


def approved_elements(proposal: Proposal) -> dict[str, dict[str, float]]:
    """Every element of the model the proposal asks for (base model + its changes)."""
    base = proposal.base_model["model"]["elements"]
    out = {n: {p: float(base[n][p]) for p in ("k", "a", "th")} for n in base}
    for name, est in proposal.elements.items():
        out[name] = {p: float(est[p]) for p in ("k", "a", "th")}
    return out


def _check_current(store: Store, proposal: Proposal, who: str, note: str) -> None:
    current = store.current_version(proposal.plant, proposal.run_id)
    if current is not None and current != proposal.base_version:
        if proposal.state == "pending":
            store.transition(
                proposal.id,
                to="stale",
                who=who,
                note=f"approval refused: controller runs version {current}",
                action="stale",
            )
        raise StoreError(
            f"proposal {proposal.id} is stale: it was computed against model version "
            f"{proposal.base_version}, the controller of {proposal.plant} now runs version "
            f"{current}; wait for a proposal on the current model"
        )


def seal_proposal(
    store: Store,
    proposal: Proposal,
    signer: Signer,
    evidence: bytes,
    controller_run: str | None = None,
) -> bytes:
    """Sign ``proposal`` (all nine elements it asks for) with the monitor's key and keep
    the envelope in the store for the gate; ``evidence`` is digested into it and
    ``controller_run`` names the controller run whose model it was computed against."""
    envelope = sign_proposal(
        signer,
        plant=proposal.plant,
        proposal_id=proposal.id,
        base_version=proposal.base_version,
        elements=approved_elements(proposal),
        evidence_sha256=hashlib.sha256(evidence).hexdigest(),
        window=(proposal.window_from_seq, proposal.window_to_seq),
        controller_run=controller_run,
    )
    save_proposal_envelope(store, proposal.id, envelope, signer.key_id)
    return envelope


def _refuse(store: Store, pid: str, who: str, reason: str) -> StoreError:
    store.conn.execute(
        "INSERT INTO decisions (proposal_id, action, who, at, note) "
        "VALUES (?, 'approve_refused', ?, ?, ?)",
        (pid, who, time.time(), reason[:2000]),
    )
    return StoreError(f"approval of {pid} refused: {reason}; the proposal stays pending")


def signed_bundle(
    store: Store,
    proposal: Proposal,
    *,
    who: str,
    note: str,
    large: bool,
    signer: Signer,
    trust: Trust,
    max_change_factor: float,
    horizon_steps: int | None = None,
) -> bytes:
    """The approval bundle for ``proposal``, checked as the controller will check it.

    ``horizon_steps`` is the controller's prediction horizon in samples: a delay must
    fit in it at the sample time of the proposal's model (``None``: not checked).

    A refusal is written to the audit trail (``approve_refused`` with the reason) and
    raised as :class:`StoreError`; nothing else changes.
    """
    from sim.approval_gate import implausible_change
    from sim.live import check_approved

    envelope = proposal_envelope(store, proposal.id)
    if envelope is None:
        raise _refuse(store, proposal.id, who, "no monitor signed this proposal")
    try:
        _, body = open_proposal(envelope, trust)
        raw = bundle(envelope, sign_approval(signer, body, approver=who, note=note, large=large))
        verified = open_bundle(raw, trust)
    except ApprovalRejected as err:
        raise _refuse(store, proposal.id, who, str(err)) from None
    approved = verified.approved
    wanted = approved_elements(proposal)
    got = {n: {"k": e.k, "a": e.a, "th": e.th} for n, e in approved.elements.items()}
    if got != wanted:
        raise _refuse(store, proposal.id, who, "the signed proposal differs from the stored one")
    current = dataclasses.replace(
        ModelMatrix.from_dict(proposal.base_model["model"]), version=proposal.base_version
    )
    reason = None
    if horizon_steps is not None:
        horizon_h = horizon_steps * current.sample_time_h
        reason = check_approved(approved, current, plant=proposal.plant, horizon_h=horizon_h)
    if reason is None and not large:
        reason = implausible_change(approved.elements, current, max_change_factor)
    if reason is not None:
        raise _refuse(store, proposal.id, who, reason)
    return raw


def approve(
    store: Store,
    pid: str,
    *,
    who: str,
    note: str = "",
    large: bool = False,
    signer: Signer,
    trust: Trust,
    max_change_factor: float,
    horizon_steps: int | None = None,
    publish: Callable[[Proposal, bytes], None],
) -> Proposal:
    """Approve a pending, current proposal and hand its signed bundle to ``publish``.

    ``publish(proposal, bundle)`` puts the bundle on the bus; it is called only after
    the approval is committed. A refusal raises :class:`StoreError` and is written to
    the audit trail; a proposal refused by the checks of :func:`signed_bundle` stays
    pending.
    """
    proposal = store.proposal(pid)
    if proposal.state != "pending":
        store.conn.execute(
            "INSERT INTO decisions (proposal_id, action, who, at, note) "
            "VALUES (?, 'approve_refused', ?, ?, ?)",
            (pid, who, time.time(), f"proposal was {proposal.state}"),
        )
        raise StoreError(
            f"proposal {pid} is {proposal.state}: only a pending proposal can be approved"
        )
    _check_current(store, proposal, who, note)
    raw = signed_bundle(
        store,
        proposal,
        who=who,
        note=note,
        large=large,
        signer=signer,
        trust=trust,
        max_change_factor=max_change_factor,
        horizon_steps=horizon_steps,
    )
    action_note = f"{note} (approved as a large change)" if large else note
    approved = store.transition(pid, to="approved", who=who, note=action_note, action="approve")
    publish(approved, raw)
    return approved


def reject(store: Store, pid: str, *, who: str, note: str = "") -> Proposal:
    """Reject a pending proposal (guarded; the decision is in the audit trail)."""
    return store.transition(pid, to="rejected", who=who, note=note, action="reject")


def operating_point_from(base_model: dict[str, Any]) -> OperatingPoint:
    """The operating point and limits stored with a proposal's base model."""
    op = base_model["operating_point"]
    return OperatingPoint(
        *(np.asarray(op[f.name], dtype=float) for f in dataclasses.fields(OperatingPoint))
    )


def predicted_effect(proposal: Proposal, controller_settings: Any) -> dict[str, Any]:
    """LOAD step settling of the redesigned vs the current controller, on the proposed model.

    Returns ``{"current_controller_h", "redesigned_controller_h", "meaning"}`` (hours;
    ``None`` = not settled within the 10 h test).
    """
    from monitor.metrics import load_settling_h
    from sim.closed_loop import step_test

    current = ModelMatrix.from_dict(proposal.base_model["model"])
    proposed = current.with_elements(
        {n: Element(**p) for n, p in approved_elements(proposal).items() if n in proposal.elements}
    )
    op = operating_point_from(proposal.base_model)
    before = step_test(proposed, current, controller_settings, op)
    after = step_test(proposed, proposed, controller_settings, op)
    return {
        "current_controller_h": load_settling_h(before),
        "redesigned_controller_h": load_settling_h(after),
        "meaning": (
            "noise-free LOAD step 0.45 -> 0.50 at 1 h, settling within 0.001, with the "
            "proposed model as the plant: the current controller vs the controller "
            "redesigned with the proposed model"
        ),
    }


def approved_message(proposal: Proposal, who: str, note: str) -> ApprovedModel:
    """The ApprovedModel the controller receives for ``proposal`` (all nine elements)."""
    return ApprovedModel(
        schema=1,
        plant=proposal.plant,
        proposal_id=proposal.id,
        approver=who,
        base_version=proposal.base_version,
        elements={n: ElementParams(**p) for n, p in approved_elements(proposal).items()},
        note=note,
    )
