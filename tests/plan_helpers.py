"""Plans for tests (not a test module): a small hand-made plan and its signed bundles."""

from __future__ import annotations

import base64
import json

from monitor.plans.signing import plan_bundle, sign_plan, sign_plan_approval
from monitor.plans.types import Plan, PlanStep
from monitor.wire.signing import Signer

__all__ = ["body_of", "genuine_bundle", "step_plan"]


def step_plan(
    *, version: int = 1, plant: str = "mill", start_h: float = 0.0, load: float = 0.42,
    margin: float = 0.02, plan_id: str = "mill-v1-plan-test",
) -> Plan:  # fmt: skip
    """LOAD to ``load`` for 0.5 h of a 1 h plan, then back to 0.45."""
    return Plan(
        plan_id=plan_id,
        plant=plant,
        base_version=version,
        kind="setpoint_steps",
        start_h=start_h,
        duration_h=1.0,
        steps=(PlanStep(0.0, "LOAD", load), PlanStep(0.5, "LOAD", 0.45)),
        elements=("g22",),
        target_power=0.9,
        threshold=0.1,
        predicted_bound={"g22": 0.01},
        predicted_power={"g22": 1.0},
        margins={"PSE": 0.03, "LOAD": margin, "SLEV": 3.55},
    )


def body_of(envelope: bytes) -> bytes:
    return base64.b64decode(json.loads(envelope)["body"])


def genuine_bundle(
    plan: Plan, monitor: Signer, approver: Signer, *, decision: str = "approve", ttl_s: float = 3600
) -> bytes:
    envelope = sign_plan(monitor, plan)
    approval = sign_plan_approval(
        approver, body_of(envelope), approver="jdoe", decision=decision, ttl_s=ttl_s
    )
    return plan_bundle(envelope, approval)
