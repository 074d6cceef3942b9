"""Signed proposals and approvals, and the bundle the controller receives.

The monitor signs each proposal (plant, id, base version, all nine elements, evidence
digest); the approver signs an approval naming the proposal by ``sha256`` of its exact
signed bytes, with the plant, id and base version again, a note, whether the change was
confirmed as large, and an expiry. Both envelopes travel together on
``.../model/approved`` as one bundle. :func:`open_bundle` is every check that needs no
model in force: size, both signatures and roles, that the approval is over this
proposal's bytes, expiry. The gate runs it before recording a decision and the
controller runs it on receipt, so they cannot disagree.
"""

from __future__ import annotations

import base64
import json
import time
from dataclasses import dataclass
from typing import Any

import msgspec

from monitor.wire.checks import check_approved
from monitor.wire.payload import (
    MAX_MESSAGE_BYTES,
    SCHEMA_VERSION,
    ApprovedModel,
    ElementParams,
    PayloadError,
)
from monitor.wire.signing import (
    SignatureRejected,
    Signer,
    Trust,
    digest,
    seal,
    unseal,
)

__all__ = [
    "APPROVAL_TTL_S",
    "MAX_NOTE_BYTES",
    "ApprovalBody",
    "ApprovalRejected",
    "ProposalBody",
    "VerifiedApproval",
    "bundle",
    "bundle_proposal_id",
    "open_bundle",
    "open_proposal",
    "sign_approval",
    "sign_proposal",
]

MAX_NOTE_BYTES = 4096
"""Longest approval note (UTF-8 bytes): the audit trail's, not an attachment store."""
APPROVAL_TTL_S = 24 * 3600.0
"""How long a signed approval may wait before the controller applies it, s."""
CLOCK_SKEW_S = 300.0
"""How far in the future an approval's ``issued_at`` may be (signer's clock), s."""


class ProposalBody(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What the monitor signs for a proposal."""

    schema: int
    plant: str
    proposal_id: str
    base_version: int
    elements: dict[str, ElementParams]
    evidence_sha256: str
    window: tuple[int, int]
    signed_at: float
    controller_run: str | None = None


class ApprovalBody(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What the approver signs: this proposal's bytes (``proposal_sha256``), as is."""

    schema: int
    plant: str
    proposal_id: str
    base_version: int
    proposal_sha256: str
    approver: str
    note: str
    large: bool
    issued_at: float
    expires_at: float


class ApprovalRejected(ValueError):
    """An approval bundle that must not be applied; ``code`` is a short word
    (``oversized``, ``malformed``, ``signature``, ``mismatch``, ``expired``, ``note``)."""

    def __init__(self, code: str, detail: str) -> None:
        super().__init__(f"{code}: {detail}")
        self.code = code
        self.detail = detail


@dataclass(frozen=True)
class VerifiedApproval:
    """A bundle whose signatures verified: the model to apply and who vouched for it."""

    approved: ApprovedModel
    large: bool
    proposal_sha256: str
    monitor: str
    approver_key: str
    expires_at: float
    controller_run: str | None = None


_ENC = msgspec.json.Encoder()
_PROPOSAL = msgspec.json.Decoder(ProposalBody)
_APPROVAL = msgspec.json.Decoder(ApprovalBody)


def sign_proposal(
    signer: Signer,
    *,
    plant: str,
    proposal_id: str,
    base_version: int,
    elements: dict[str, dict[str, float]],
    evidence_sha256: str,
    window: tuple[int, int],
    controller_run: str | None = None,
) -> bytes:
    """The monitor's signed envelope of a proposal (``elements``: all nine, k/a/th;
    ``controller_run``: the run id of the controller model it was computed against)."""
    body = ProposalBody(
        schema=SCHEMA_VERSION,
        plant=plant,
        proposal_id=proposal_id,
        base_version=base_version,
        elements={
            n: ElementParams(float(e["k"]), float(e["a"]), float(e["th"]))
            for n, e in elements.items()
        },
        evidence_sha256=evidence_sha256,
        window=window,
        signed_at=time.time(),
        controller_run=controller_run,
    )
    return seal("proposal", _ENC.encode(body), signer)


def open_proposal(envelope: bytes | dict[str, Any], trust: Trust) -> tuple[ProposalBody, bytes]:
    """A proposal envelope verified against ``trust``: its body and exact bytes."""
    try:
        opened = unseal("proposal", envelope, trust)
    except SignatureRejected as err:
        raise ApprovalRejected("signature", f"proposal: {err}") from None
    try:
        return _PROPOSAL.decode(opened.body), opened.body
    except (msgspec.DecodeError, msgspec.ValidationError) as err:
        raise ApprovalRejected("malformed", f"proposal body: {err}") from None


def sign_approval(
    signer: Signer,
    proposal_bytes: bytes,
    *,
    approver: str,
    note: str = "",
    large: bool = False,
    ttl_s: float = APPROVAL_TTL_S,
) -> bytes:
    """The approver's signed envelope over a proposal's exact signed bytes."""
    if len(note.encode()) > MAX_NOTE_BYTES:
        raise ApprovalRejected(
            "note", f"note is {len(note.encode())} bytes, at most {MAX_NOTE_BYTES}"
        )
    p = json.loads(proposal_bytes)  # the fields named again; the bytes are what is approved
    now = time.time()
    body = ApprovalBody(
        schema=SCHEMA_VERSION,
        plant=p["plant"],
        proposal_id=p["proposal_id"],
        base_version=p["base_version"],
        proposal_sha256=digest(proposal_bytes),
        approver=approver,
        note=note,
        large=large,
        issued_at=now,
        expires_at=now + ttl_s,
    )
    return seal("approval", _ENC.encode(body), signer)


def bundle(proposal_envelope: bytes, approval_envelope: bytes) -> bytes:
    """The payload put on ``.../model/approved``: both envelopes, verbatim."""
    return json.dumps(
        {
            "schema": SCHEMA_VERSION,
            "proposal": json.loads(proposal_envelope),
            "approval": json.loads(approval_envelope),
        },
        separators=(",", ":"),
    ).encode()


def bundle_proposal_id(raw: bytes) -> str | None:
    """The proposal id a bundle (or an unsigned approval) claims, unverified: only to
    name it in a refusal."""
    try:
        doc = json.loads(raw)
        if "approval" in doc:
            doc = json.loads(base64.b64decode(doc["approval"]["body"], validate=True))
        value = doc.get("proposal_id")
    except (ValueError, KeyError, TypeError, AttributeError, RecursionError):
        return None
    return value if isinstance(value, str) else None


def open_bundle(raw: bytes, trust: Trust, now: float | None = None) -> VerifiedApproval:
    """Every check of an approval bundle that needs no model in force.

    Raises
    ------
    ApprovalRejected
        Too large, malformed, a signature that does not verify or a key not trusted
        for its role, an approval over other bytes, plant, id or base version than the
        proposal's, an expired or future approval, a note over :data:`MAX_NOTE_BYTES`.
    """
    if len(raw) > MAX_MESSAGE_BYTES:
        raise ApprovalRejected("oversized", f"{len(raw)} bytes > {MAX_MESSAGE_BYTES}")
    try:
        doc = json.loads(raw)
        if not isinstance(doc, dict) or doc.get("schema") != SCHEMA_VERSION:
            raise ValueError("not a bundle of schema 1")
        proposal_env, approval_env = doc["proposal"], doc["approval"]
        if not isinstance(proposal_env, dict) or not isinstance(approval_env, dict):
            raise ValueError("envelopes must be objects")
    except (ValueError, KeyError, TypeError, RecursionError) as err:
        raise ApprovalRejected(
            "signature", f"not a signed approval bundle ({type(err).__name__}: {err})"[:300]
        ) from None
    proposal, proposal_bytes = open_proposal(proposal_env, trust)
    try:
        opened = unseal("approval", approval_env, trust)
    except SignatureRejected as err:
        raise ApprovalRejected("signature", f"approval: {err}") from None
    try:
        a = _APPROVAL.decode(opened.body)
    except (msgspec.DecodeError, msgspec.ValidationError) as err:
        raise ApprovalRejected("malformed", f"approval body: {err}") from None
    if a.proposal_sha256 != digest(proposal_bytes):
        raise ApprovalRejected("mismatch", "the approval is over another proposal's content")
    for field in ("plant", "proposal_id", "base_version"):
        if getattr(a, field) != getattr(proposal, field):
            raise ApprovalRejected("mismatch", f"approval and proposal differ in {field}")
    if len(a.note.encode()) > MAX_NOTE_BYTES:
        raise ApprovalRejected("note", f"note over {MAX_NOTE_BYTES} bytes")
    t = time.time() if now is None else now
    if t > a.expires_at:
        raise ApprovalRejected("expired", f"approval expired {t - a.expires_at:.0f} s ago")
    if a.issued_at > t + CLOCK_SKEW_S:
        raise ApprovalRejected("expired", "approval issued in the future")
    approved = ApprovedModel(
        schema=SCHEMA_VERSION,
        plant=a.plant,
        proposal_id=a.proposal_id,
        approver=a.approver,
        base_version=a.base_version,
        elements=proposal.elements,
        note=a.note,
    )
    try:
        check_approved(approved)
    except PayloadError as err:
        raise ApprovalRejected("malformed", str(err)) from None
    return VerifiedApproval(
        approved,
        a.large,
        a.proposal_sha256,
        proposal_env["key_id"],
        opened.key_id,
        a.expires_at,
        proposal.controller_run,
    )
