"""The controller runs a plan only from a verified, approved bundle, and stops it.

A real :class:`~sim.live.LiveLoop` (plant, MPC) with its :class:`~sim.plan_execution.PlanExecutor`;
the bundles are signed with keys made here (the genuine monitor and approver, trusted by
the controller) or by a forger's keys (not trusted).
"""

from __future__ import annotations

import json

import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from monitor.config import load_config
from monitor.plans.signing import plan_bundle, sign_plan, sign_plan_approval
from monitor.plans.types import Plan, bound_for_power, power_from_bound
from monitor.wire.signing import Signer, Trust
from sim.live import LiveLoop
from sim.plan_execution import PlanExecutor
from sim.scenario import load_scenario
from tests.plan_helpers import body_of, genuine_bundle, step_plan

LOAD = 1


def _signer(role: str) -> Signer:
    return Signer(Ed25519PrivateKey.generate(), role, role)


MONITOR, APPROVER = _signer("monitor"), _signer("approval")
FORGER_MONITOR, FORGER_APPROVER = _signer("monitor"), _signer("approval")


@pytest.fixture()
def loop() -> LiveLoop:
    loop = LiveLoop(load_scenario("nominal"), load_config(None).controller, chunk=120)
    loop.plans = PlanExecutor(
        Trust([MONITOR.trusted(), APPROVER.trusted()]),
        plant="mill",
        sample_time_h=loop.sample_time_h,
        op=loop.op,
    )
    return loop


def _refusal(loop: LiveLoop, raw: bytes) -> str | None:
    assert loop.plans is not None
    return loop.plans.receive(raw, seq=loop.n, version=loop.version)


def test_unsigned_forged_edited_stale_and_replayed_plans_are_refused(loop: LiveLoop) -> None:
    plan = step_plan(version=loop.version)
    other = step_plan(version=loop.version, load=0.31, plan_id="mill-v1-plan-other")
    unsigned = json.dumps({"schema": 1, "plan": plan.as_dict(), "approval": {}}).encode()
    env = sign_plan(MONITOR, plan)
    over_other = sign_plan_approval(APPROVER, body_of(sign_plan(MONITOR, other)), approver="x")
    cases = {
        "unsigned": (unsigned, "signature"),
        "forged monitor": (genuine_bundle(plan, FORGER_MONITOR, APPROVER), "signature"),
        "forged approver": (genuine_bundle(plan, MONITOR, FORGER_APPROVER), "signature"),
        "approval of another plan": (plan_bundle(env, over_other), "mismatch"),
        "expired": (genuine_bundle(plan, MONITOR, APPROVER, ttl_s=-1.0), "expired"),
        "stale": (genuine_bundle(step_plan(version=loop.version + 1), MONITOR, APPROVER), "stale"),
        "other plant": (genuine_bundle(step_plan(plant="mill2"), MONITOR, APPROVER), "wrong_plant"),
        "outside limits": (genuine_bundle(step_plan(load=0.55), MONITOR, APPROVER), "limits"),
        "junk": (b"[" * 10_000, "signature"),
    }
    for name, (raw, code) in cases.items():
        why = _refusal(loop, raw)
        assert why is not None and why.startswith(code), (name, why)
    assert loop.plans is not None and loop.plans.active is None
    assert _refusal(loop, genuine_bundle(plan, MONITOR, APPROVER)) is None
    assert loop.plans.active is not None
    again = _refusal(loop, genuine_bundle(plan, MONITOR, APPROVER))
    assert again is not None and again.startswith("replay")


def _run(loop: LiveLoop, samples: int) -> list[float]:
    return [float(loop.step()[3][LOAD]) for _ in range(samples)]


def test_an_admitted_plan_moves_its_set_point_and_ends_on_time(loop: LiveLoop) -> None:
    plan = step_plan(version=loop.version)
    assert _refusal(loop, genuine_bundle(plan, MONITOR, APPROVER)) is None
    n = round(plan.duration_h / loop.sample_time_h)
    r = _run(loop, n + 20)
    half = n // 2
    assert r[:half] == [0.42] * half and r[half:n] == [0.45] * (n - half)
    assert loop.plans is not None and loop.plans.runs[-1].outcome == "completed"


def test_a_signed_cancellation_stops_the_plan_and_restores_the_routine(loop: LiveLoop) -> None:
    plan = step_plan(version=loop.version)
    assert _refusal(loop, genuine_bundle(plan, MONITOR, APPROVER)) is None
    assert _run(loop, 10) == [0.42] * 10
    forged = genuine_bundle(plan, MONITOR, FORGER_APPROVER, decision="cancel")
    assert _refusal(loop, forged) is not None  # a forged cancellation is refused too
    assert _refusal(loop, genuine_bundle(plan, MONITOR, APPROVER, decision="cancel")) is None
    assert _run(loop, 10) == [0.45] * 10
    assert loop.plans is not None and loop.plans.runs[-1].outcome == "cancelled"


def test_the_controller_stops_a_plan_whose_cv_leaves_its_margin(loop: LiveLoop) -> None:
    # LOAD rests at 0.45, 0.05 below its upper limit: a margin of 0.12 leaves it outside
    plan = step_plan(version=loop.version, margin=0.12)
    assert _refusal(loop, genuine_bundle(plan, MONITOR, APPROVER)) is None
    _run(loop, 5)
    assert loop.plans is not None
    run = loop.plans.runs[-1]
    assert run.outcome == "stopped" and run.reason.startswith("margin: LOAD")
    assert _run(loop, 5) == [0.45] * 5


def test_power_and_bound_are_inverse_and_a_material_error_at_the_bound_has_half_power() -> None:
    assert power_from_bound(0.1, 0.1) == pytest.approx(0.5)
    for p in (0.6, 0.9, 0.99):
        assert power_from_bound(bound_for_power(p, 0.1), 0.1) == pytest.approx(p)
    assert power_from_bound(None, 0.1) == 0.0 and power_from_bound(float("inf"), 0.1) == 0.0


def test_a_plan_survives_its_dictionary_form() -> None:
    plan = step_plan()
    assert Plan.from_dict(json.loads(json.dumps(plan.as_dict()))) == plan
    with pytest.raises(ValueError, match="plan kind"):
        Plan.from_dict({**plan.as_dict(), "kind": "random"})
