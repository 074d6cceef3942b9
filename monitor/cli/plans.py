"""``mpm plans``, ``mpm cancel``, and plan ids in ``mpm show`` / ``approve`` / ``reject``.

A plan id given to ``mpm show``, ``mpm approve`` or ``mpm reject`` is handled here (the
proposal commands call :func:`plan_command` first): the plan is shown with its steps,
predicted power and margins; an approval is signed with the approval key and put on
``<prefix>/<plant>/plan/approved`` for the controller, which verifies it itself.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

from monitor.cli.service import add_state_dir, state_dir

__all__ = ["add_plans_command", "plan_command"]


def _is_plan(args: argparse.Namespace) -> bool:
    import re

    from monitor.store.database import Store, StoreError
    from monitor.store.plans import is_plan

    if re.fullmatch(r"p[0-9a-f]{10}", args.id):  # a proposal id: the store is not opened
        return False

    try:
        with Store(state_dir(args), readonly=True) as store:
            return is_plan(store, args.id)
    except StoreError:
        return False


def plan_command(args: argparse.Namespace, verb: str) -> int | None:
    """Run ``verb`` (``show``, ``approve``, ``reject``) on a plan id; ``None`` if
    ``args.id`` is no plan (the proposal command goes on)."""
    if not _is_plan(args):
        return None
    return {"show": _show, "approve": _approve, "reject": _reject}[verb](args)


def _show(args: argparse.Namespace) -> int:
    from monitor.review.plans import plan_markdown
    from monitor.store.database import Store
    from monitor.store.plans import plan_decisions, stored_plan

    with Store(state_dir(args), readonly=True) as store:
        p = stored_plan(store, args.id)
        audit = plan_decisions(store, args.id)
    if getattr(args, "json", False):
        print(json.dumps({**p.as_dict(), "audit": audit}, indent=2))
        return 0
    print(plan_markdown(p.plan, p.state))
    for d in audit:
        print(
            f"  {time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime(d['at']))}Z {d['action']} "
            f"by {d['who']}: {d['note']}"
        )
    return 0


def _publish_and(
    args: argparse.Namespace, act: Callable[..., Any], states: tuple[str, ...]
) -> tuple[Any, str]:
    """Run ``act`` with a publisher on the plan's ``plan/approved`` key (refused before
    the bus when the plan is in none of ``states``)."""
    import zenoh

    from monitor.cli.service import zenoh_config
    from monitor.gate.approval import approver_identity
    from monitor.operations.keys import signer_for, trust_for
    from monitor.store.database import Store, StoreError
    from monitor.store.plans import stored_plan
    from monitor.wire.transport import keys, open_session

    config, settings = zenoh_config(args)
    who = approver_identity(config.monitor.approver or settings.user or "")
    checks = {"signer": signer_for(settings, "approval"), "trust": trust_for(settings), "who": who}
    with Store(state_dir(args)) as store:
        stored = stored_plan(store, args.id)
        if stored.state not in states:
            raise StoreError(f"plan {args.id} is {stored.state}, not {' or '.join(states)}")
    with Store(state_dir(args)) as store, open_session(settings) as session:
        plant = stored.plan.plant
        key = f"{keys(settings.prefix, plant).root}/plan/approved"
        pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + args.timeout
        while not pub.matching_status.matching:  # type: ignore[attr-defined]
            if time.monotonic() > deadline:
                raise StoreError(f"no controller listens on {key} (waited {args.timeout} s)")
            time.sleep(0.02)
        done = act(store, args.id, **checks, note=args.note, publish=pub.put)
        pub.undeclare()
    return done, who


def _approve(args: argparse.Namespace) -> int:
    from monitor.gate.plans import approve_plan

    p, who = _publish_and(args, approve_plan, ("pending",))
    print(f"approved plan {p.plan.plan_id} for {p.plan.plant} by {who}; published on the bus")
    return 0


def _cancel(args: argparse.Namespace) -> int:
    from monitor.gate.plans import cancel_plan

    p, who = _publish_and(args, cancel_plan, ("pending", "approved"))
    print(f"cancelled plan {p.plan.plan_id} for {p.plan.plant} by {who}; published on the bus")
    return 0


def _reject(args: argparse.Namespace) -> int:
    from monitor.config import load_config
    from monitor.gate.approval import approver_identity
    from monitor.gate.plans import reject_plan
    from monitor.store.database import Store

    config = load_config(args.config)
    who = approver_identity(config.monitor.approver or config.zenoh.user or "")
    with Store(state_dir(args)) as store:
        p = reject_plan(store, args.id, who=who, note=args.note)
    print(f"rejected plan {p.plan.plan_id} for {p.plan.plant} by {who}")
    return 0


def _list(args: argparse.Namespace) -> int:
    from monitor.store.database import Store
    from monitor.store.plans import stored_plans

    with Store(state_dir(args), readonly=True) as store:
        plans = stored_plans(store, plant=args.plant)
    if args.json:
        print(json.dumps([p.as_dict() for p in plans], indent=2))
        return 0
    for p in plans:
        steps = "; ".join(f"{s.variable} {s.value:.4g} at +{s.at_h:.2f} h" for s in p.plan.steps)
        print(f"{p.plan.plan_id}  {p.state}  {','.join(p.plan.elements)}  {steps}")
    return 0


def add_plans_command(subparsers: Any) -> None:
    """``mpm plans`` (list) and ``mpm cancel PLAN_ID``."""
    from monitor.cli.zenoh_options import add_zenoh_arguments

    p = subparsers.add_parser("plans", help="excitation plans of the monitor")
    p.add_argument("--plant", help="only this plant")
    p.add_argument("--json", action="store_true", help="print JSON")
    add_state_dir(p)
    p.set_defaults(func=_list)
    c = subparsers.add_parser("cancel", help="cancel a pending or running excitation plan")
    c.add_argument("id")
    c.add_argument("--note", default="", help="why (kept in the audit trail)")
    c.add_argument("--config", help="mpm.toml overriding the bundled defaults")
    c.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the controller")
    add_state_dir(c)
    add_zenoh_arguments(c)
    c.set_defaults(func=_cancel)
