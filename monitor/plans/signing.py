"""Signed excitation plans and their approvals, signed like model proposals.

The monitor signs the plan (kind ``plan``, a monitor key); the engineer signs an
approval (kind ``plan_approval``, an approval key) naming the plan by ``sha256`` of its
exact signed bytes, with the plant, plan id and base version again and an expiry. Both
travel as one bundle on ``mpm/<plant>/plan/approved``; a cancellation is a signed
``plan_approval`` with ``decision = "cancel"``. :func:`open_plan_bundle` is every check
that needs no controller state; the controller runs it itself on receipt.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import Any

import msgspec

from monitor.plans.types import Plan
from monitor.wire.approvals import APPROVAL_TTL_S, CLOCK_SKEW_S, ApprovalRejected
from monitor.wire.payload import MAX_MESSAGE_BYTES
from monitor.wire.signing import SignatureRejected, Signer, Trust, digest, seal, unseal

__all__ = [
    "DECISIONS",
    "PlanApprovalBody",
    "VerifiedPlan",
    "open_plan",
    "open_plan_bundle",
    "plan_bundle",
    "plan_key",
    "sign_plan",
    "sign_plan_approval",
]

DECISIONS = ("approve", "cancel")


def plan_key(plant: str, what: str) -> str:
    """Zenoh key of a plan message: ``mpm/<plant>/plan/<what>`` (``proposed``,
    ``approved``, ``event``)."""
    return f"mpm/{plant}/plan/{what}"


class PlanApprovalBody(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What the engineer signs for a plan: its bytes (``plan_sha256``), as is."""

    schema: int
    plant: str
    plan_id: str
    base_version: int
    plan_sha256: str
    approver: str
    decision: str
    issued_at: float
    expires_at: float


@dataclass(frozen=True)
class VerifiedPlan:
    """A plan bundle whose signatures verified."""

    plan: Plan
    decision: str
    approver: str
    plan_sha256: str
    monitor_key: str
    approver_key: str


_ENC = msgspec.json.Encoder()
_APPROVAL = msgspec.json.Decoder(PlanApprovalBody)


def sign_plan(signer: Signer, plan: Plan) -> bytes:
    """The monitor's signed envelope of ``plan``."""
    return seal("plan", json.dumps(plan.as_dict(), sort_keys=True).encode(), signer)


def open_plan(envelope: bytes | dict[str, Any], trust: Trust) -> tuple[Plan, bytes]:
    """A plan envelope verified against ``trust``: the plan and its exact bytes."""
    try:
        opened = unseal("plan", envelope, trust)
    except SignatureRejected as err:
        raise ApprovalRejected("signature", f"plan: {err}") from None
    try:
        return Plan.from_dict(json.loads(opened.body)), opened.body
    except (ValueError, KeyError, TypeError, AttributeError, RecursionError) as err:
        raise ApprovalRejected("malformed", f"plan body: {type(err).__name__}: {err}") from None


def sign_plan_approval(
    signer: Signer,
    plan_bytes: bytes,
    *,
    approver: str,
    decision: str = "approve",
    ttl_s: float = APPROVAL_TTL_S,
) -> bytes:
    """The engineer's signed envelope over a plan's exact signed bytes."""
    if decision not in DECISIONS:
        raise ValueError(f"decision {decision!r}, expected one of {', '.join(DECISIONS)}")
    p = json.loads(plan_bytes)
    now = time.time()
    body = PlanApprovalBody(
        schema=1,
        plant=p["plant"],
        plan_id=p["plan_id"],
        base_version=p["base_version"],
        plan_sha256=digest(plan_bytes),
        approver=approver,
        decision=decision,
        issued_at=now,
        expires_at=now + ttl_s,
    )
    return seal("plan_approval", _ENC.encode(body), signer)


def plan_bundle(plan_envelope: bytes, approval_envelope: bytes) -> bytes:
    """The payload put on ``mpm/<plant>/plan/approved``: both envelopes, verbatim."""
    return json.dumps(
        {"schema": 1, "plan": json.loads(plan_envelope), "approval": json.loads(approval_envelope)},
        separators=(",", ":"),
    ).encode()


def open_plan_bundle(raw: bytes, trust: Trust, now: float | None = None) -> VerifiedPlan:
    """Every check of a plan bundle that needs no controller state.

    Raises
    ------
    ApprovalRejected
        Too large, malformed, unsigned, a signature that does not verify or a key not
        trusted for its role, an approval over other bytes, plant, id or base version
        than the plan's, an unknown decision, an expired or future approval.
    """
    if len(raw) > MAX_MESSAGE_BYTES:
        raise ApprovalRejected("oversized", f"{len(raw)} bytes > {MAX_MESSAGE_BYTES}")
    try:
        doc = json.loads(raw)
        if not isinstance(doc, dict) or doc.get("schema") != 1:
            raise ValueError("not a plan bundle of schema 1")
        plan_env, approval_env = doc["plan"], doc["approval"]
        if not isinstance(plan_env, dict) or not isinstance(approval_env, dict):
            raise ValueError("envelopes must be objects")
    except (ValueError, KeyError, TypeError, RecursionError) as err:
        raise ApprovalRejected(
            "signature", f"not a signed plan bundle ({type(err).__name__}: {err})"[:300]
        ) from None
    plan, plan_bytes = open_plan(plan_env, trust)
    try:
        opened = unseal("plan_approval", approval_env, trust)
    except SignatureRejected as err:
        raise ApprovalRejected("signature", f"plan approval: {err}") from None
    try:
        a = _APPROVAL.decode(opened.body)
    except (msgspec.DecodeError, msgspec.ValidationError) as err:
        raise ApprovalRejected("malformed", f"plan approval body: {err}") from None
    if a.plan_sha256 != digest(plan_bytes):
        raise ApprovalRejected("mismatch", "the approval is over another plan's content")
    for field, value in (
        ("plant", plan.plant),
        ("plan_id", plan.plan_id),
        ("base_version", plan.base_version),
    ):
        if getattr(a, field) != value:
            raise ApprovalRejected("mismatch", f"approval and plan differ in {field}")
    if a.decision not in DECISIONS:
        raise ApprovalRejected("malformed", f"decision {a.decision!r}")
    t = time.time() if now is None else now
    if t > a.expires_at:
        raise ApprovalRejected("expired", f"plan approval expired {t - a.expires_at:.0f} s ago")
    if a.issued_at > t + CLOCK_SKEW_S:
        raise ApprovalRejected("expired", "plan approval issued in the future")
    return VerifiedPlan(
        plan, a.decision, a.approver, a.plan_sha256, str(plan_env.get("key_id")), opened.key_id
    )
