"""Excitation plans in the monitor store: filed, decided, and how they ended.

A plan is filed once with the monitor's signed envelope (``file_plan`` on a known id
changes nothing: a replayed window does not file it twice); its decisions are guarded
transitions written in one transaction with the decision row, like a proposal's:
``pending`` to ``approved`` or ``rejected``; ``approved`` to ``cancelled``,
``completed``, ``stopped`` or ``refused`` as the controller reports.
"""

from __future__ import annotations

import json
import sqlite3
import time
from dataclasses import dataclass
from typing import Any

from monitor.plans.types import Plan
from monitor.store.database import Store
from monitor.store.opening import StoreError

__all__ = [
    "StoredPlan",
    "decide_plan",
    "file_plan",
    "plan_decisions",
    "stored_plan",
    "stored_plans",
]

TRANSITIONS: dict[str, tuple[str, ...]] = {
    "approved": ("pending",),
    "rejected": ("pending",),
    "cancelled": ("pending", "approved"),
    "completed": ("approved",),
    "stopped": ("approved",),
    "refused": ("approved",),
}
"""The states each decision may leave."""


@dataclass(frozen=True)
class StoredPlan:
    """One row of ``plans``: the plan, its state and the monitor's signed envelope."""

    plan: Plan
    state: str
    created_at: float
    updated_at: float
    envelope: bytes
    run_id: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {
            **self.plan.as_dict(),
            "state": self.state,
            "created_at": self.created_at,
            "updated_at": self.updated_at,
            "run_id": self.run_id,
        }


def _row(row: sqlite3.Row) -> StoredPlan:
    return StoredPlan(
        Plan.from_dict(json.loads(row["plan"])),
        row["state"],
        row["created_at"],
        row["updated_at"],
        bytes(row["envelope"]),
        row["run_id"],
    )


def _has_plans(store: Store) -> bool:
    """Whether the store has the plan tables (a read-only schema-2 store has not)."""
    q = "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = 'plans'"
    return store.conn.execute(q).fetchone() is not None


def file_plan(store: Store, plan: Plan, envelope: bytes, *, run_id: str = "") -> StoredPlan:
    """File ``plan`` (pending) with its signed envelope; a known id is left as it is."""
    now = time.time()
    with store.transaction() as c:
        done = c.execute(
            "INSERT INTO plans (id, plant, base_version, state, created_at, updated_at, "
            "start_h, elements, plan, envelope, run_id) VALUES (?,?,?,?,?,?,?,?,?,?,?) "
            "ON CONFLICT (id) DO NOTHING",
            (
                plan.plan_id, plan.plant, plan.base_version, "pending", now, now, plan.start_h,
                ",".join(plan.elements), json.dumps(plan.as_dict()), envelope, run_id,
            ),
        )  # fmt: skip
        if done.rowcount:
            c.execute(
                "INSERT INTO plan_decisions (plan_id, action, who, at) VALUES (?,?,?,?)",
                (plan.plan_id, "filed", plan.planner or "monitor", now),
            )
    return stored_plan(store, plan.plan_id)


def stored_plan(store: Store, plan_id: str) -> StoredPlan:
    """The plan ``plan_id``; :class:`StoreError` if there is none."""
    row = (
        store.conn.execute("SELECT * FROM plans WHERE id = ?", (plan_id,)).fetchone()
        if _has_plans(store)
        else None
    )
    if row is None:
        raise StoreError(f"no plan {plan_id!r} in {store.path}")
    return _row(row)


def is_plan(store: Store, plan_id: str) -> bool:
    """Whether ``plan_id`` names a plan of this store."""
    if not _has_plans(store):
        return False
    return store.conn.execute("SELECT 1 FROM plans WHERE id = ?", (plan_id,)).fetchone() is not None


def stored_plans(store: Store, *, plant: str | None = None) -> list[StoredPlan]:
    """Every plan, oldest first (of ``plant`` only, if given)."""
    if not _has_plans(store):
        return []
    sql, args = "SELECT * FROM plans", tuple[str, ...]()
    if plant is not None:
        sql, args = sql + " WHERE plant = ?", (plant,)
    return [_row(r) for r in store.conn.execute(sql + " ORDER BY created_at, id", args)]


def decide_plan(store: Store, plan_id: str, to: str, *, who: str, note: str = "") -> StoredPlan:
    """Move ``plan_id`` to state ``to`` (:data:`TRANSITIONS`), with the decision row.

    Raises :class:`StoreError` when the plan is unknown or not in a state ``to`` may
    leave (e.g. approving a rejected plan)."""
    if to not in TRANSITIONS:
        raise ValueError(f"unknown plan decision {to!r}")
    current = stored_plan(store, plan_id).state
    allowed = TRANSITIONS[to]
    with store.transaction() as c:
        marks = ",".join("?" * len(allowed))
        done = c.execute(
            f"UPDATE plans SET state = ?, updated_at = ? WHERE id = ? AND state IN ({marks})",
            (to, time.time(), plan_id, *allowed),
        )
        if not done.rowcount:
            raise StoreError(f"plan {plan_id} is {current}, cannot become {to}")
        c.execute(
            "INSERT INTO plan_decisions (plan_id, action, who, at, note) VALUES (?,?,?,?,?)",
            (plan_id, to, who, time.time(), note),
        )
    return stored_plan(store, plan_id)


def plan_decisions(store: Store, plan_id: str) -> list[dict[str, Any]]:
    """The plan's audit trail, oldest first."""
    if not _has_plans(store):
        return []
    rows = store.conn.execute(
        "SELECT action, who, at, note FROM plan_decisions WHERE plan_id = ? ORDER BY id",
        (plan_id,),
    )
    return [dict(r) for r in rows]
