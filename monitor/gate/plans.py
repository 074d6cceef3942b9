"""The engineer's gate for excitation plans: the same checks and signatures as models.

:func:`approve_plan` re-verifies the monitor's signature on the stored plan (with the
trust list the controller uses), signs the engineer's approval over those exact bytes,
records the decision and hands the bundle to ``publish``; :func:`reject_plan` records a
refusal; :func:`cancel_plan` signs a cancellation the controller obeys while the plan
runs. A plan that is not pending (or, for a cancellation, approved) is refused with the
attempt recorded nowhere but the error.
"""

from __future__ import annotations

from collections.abc import Callable

from monitor.plans.signing import open_plan, plan_bundle, sign_plan_approval
from monitor.store.database import Store
from monitor.store.opening import StoreError
from monitor.store.plans import StoredPlan, decide_plan, stored_plan
from monitor.wire.approvals import ApprovalRejected
from monitor.wire.signing import Signer, Trust

__all__ = ["approve_plan", "cancel_plan", "reject_plan", "signed_plan_bundle"]


def signed_plan_bundle(
    stored: StoredPlan, *, signer: Signer, trust: Trust, who: str, decision: str = "approve"
) -> bytes:
    """The bundle of ``stored``'s signed plan and a fresh ``decision`` signed by ``signer``.

    Raises :class:`StoreError` when the stored envelope no longer verifies (an edited
    row, or a monitor key the trust list dropped)."""
    try:
        plan, body = open_plan(stored.envelope, trust)
    except ApprovalRejected as err:
        raise StoreError(f"plan {stored.plan.plan_id} is not approvable: {err}") from None
    if plan != stored.plan:
        raise StoreError(
            f"plan {stored.plan.plan_id}: the stored row differs from its signed bytes"
        )
    approval = sign_plan_approval(signer, body, approver=who, decision=decision)
    return plan_bundle(stored.envelope, approval)


def approve_plan(
    store: Store,
    plan_id: str,
    *,
    signer: Signer,
    trust: Trust,
    who: str,
    note: str = "",
    publish: Callable[[bytes], None],
) -> StoredPlan:
    """Approve a pending plan: verify, sign, publish, record (in that order)."""
    stored = stored_plan(store, plan_id)
    if stored.state != "pending":
        raise StoreError(f"plan {plan_id} is {stored.state}, not pending")
    raw = signed_plan_bundle(stored, signer=signer, trust=trust, who=who)
    publish(raw)
    return decide_plan(store, plan_id, "approved", who=who, note=note)


def reject_plan(store: Store, plan_id: str, *, who: str, note: str = "") -> StoredPlan:
    """Reject a pending plan (it is never sent to the controller)."""
    return decide_plan(store, plan_id, "rejected", who=who, note=note)


def cancel_plan(
    store: Store,
    plan_id: str,
    *,
    signer: Signer,
    trust: Trust,
    who: str,
    note: str = "",
    publish: Callable[[bytes], None],
) -> StoredPlan:
    """Cancel a pending or approved plan: a signed cancellation for the controller."""
    stored = stored_plan(store, plan_id)
    if stored.state not in ("pending", "approved"):
        raise StoreError(f"plan {plan_id} is {stored.state}: nothing to cancel")
    publish(signed_plan_bundle(stored, signer=signer, trust=trust, who=who, decision="cancel"))
    return decide_plan(store, plan_id, "cancelled", who=who, note=note)
