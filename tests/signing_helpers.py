"""Signed messages for tests (not a test module): the test run's keys, bundles, openers.

Every process a test starts uses the key directory ``tests/conftest.py`` makes for the
run (``MPM_KEY_DIR``), so these helpers sign as the genuine monitor and approver would,
and open what ``mpm sim`` signs. A forger in a test signs with a key of its own.
"""

from __future__ import annotations

import json
from typing import Any

import msgspec

from monitor.operations.keys import signer_for, trust_for
from monitor.wire import payload as pl
from monitor.wire.approvals import bundle, sign_approval
from monitor.wire.signing import Signer, Trust, seal, unseal
from monitor.wire.transport import ZenohSettings

__all__ = ["local_signer", "local_trust", "opened", "signed_bundle"]


def local_trust() -> Trust:
    """What every process of the test run trusts (the run's key directory)."""
    return trust_for(ZenohSettings())


def local_signer(role: str) -> Signer:
    """The run's genuine key of ``role`` (``monitor``, ``approval`` or ``controller``)."""
    return signer_for(ZenohSettings(), role)


def opened(kind: str, raw: bytes) -> bytes:
    """The body of a message the controller signed (``model``, ``event``, ``history``)."""
    return unseal(kind, raw, local_trust()).body


def signed_bundle(
    approved: pl.ApprovedModel,
    *,
    large: bool = False,
    monitor: Signer | None = None,
    approver: Signer | None = None,
    edit: dict[str, dict[str, float]] | None = None,
    controller_run: str | None = None,
) -> bytes:
    """The approval bundle of ``approved`` (its elements as the signed proposal), signed
    by the run's monitor and approval keys unless others are given. ``edit`` changes
    element parameters in the proposal bytes (stdlib ``json``: NaN gets through);
    ``controller_run`` is the run id of the model it was computed against."""
    elements: dict[str, Any] = msgspec.to_builtins(approved.elements)
    for name, params in (edit or {}).items():
        elements[name].update(params)
    body = json.dumps(
        {
            "schema": 1,
            "plant": approved.plant,
            "proposal_id": approved.proposal_id,
            "base_version": approved.base_version,
            "elements": elements,
            "evidence_sha256": "0" * 64,
            "window": [0, 1],
            "signed_at": 0.0,
            "controller_run": controller_run,
        }
    ).encode()
    proposal = seal("proposal", body, monitor or local_signer("monitor"))
    approval = sign_approval(
        approver or local_signer("approval"),
        body,
        approver=approved.approver,
        note=approved.note,
        large=large,
    )
    return bundle(proposal, approval)
