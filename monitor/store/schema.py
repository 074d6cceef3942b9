"""The monitor store's tables and its proposal record.

:data:`SCHEMA` creates the tables of a new store (its version is
:data:`SCHEMA_VERSION`, kept in ``PRAGMA user_version``); :class:`Proposal` is one
row of ``proposals`` decoded, and :func:`proposal_id` the deterministic id of a
finding, derived from its natural key (plant, controller run, base model version,
flagged set), so a replayed window refreshes the same proposal rather than filing
another, and a new run of the controller files its own. Every row of a plant's
analysis (proposals, verdicts, model versions, resume position) carries the run id the
controller announced with its model (``''`` for a controller that announces none);
:data:`MIGRATE_1_TO_2` gives a version-1 store's rows that empty run.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "DB_NAME",
    "MIGRATE_1_TO_2",
    "PLAN_STATES",
    "PLAN_TABLES",
    "PROPOSAL_STATES",
    "SCHEMA",
    "SCHEMA_VERSION",
    "Proposal",
    "proposal_from_row",
    "proposal_id",
]

SCHEMA_VERSION = 3
DB_NAME = "monitor.sqlite3"
PROPOSAL_STATES = (
    "pending",
    "approved",
    "rejected",
    "stale",
    "applied",
    "refused",
    "withdrawn",
)

PLAN_STATES = ("pending", "approved", "rejected", "cancelled", "completed", "stopped", "refused")
PLAN_TABLES = """
CREATE TABLE IF NOT EXISTS plans (
    id TEXT PRIMARY KEY,
    plant TEXT NOT NULL,
    base_version INTEGER NOT NULL,
    state TEXT NOT NULL,
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL,
    start_h REAL NOT NULL,
    elements TEXT NOT NULL,
    plan TEXT NOT NULL,
    envelope BLOB NOT NULL,
    run_id TEXT NOT NULL DEFAULT ''
);
CREATE TABLE IF NOT EXISTS plan_decisions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    plan_id TEXT NOT NULL REFERENCES plans(id),
    action TEXT NOT NULL,
    who TEXT NOT NULL,
    at REAL NOT NULL,
    note TEXT NOT NULL DEFAULT ''
)
"""
"""Excitation plans (schema 3): each plan with its signed envelope, and its decisions."""

SCHEMA = (
    """
CREATE TABLE proposals (
    id TEXT PRIMARY KEY,
    plant TEXT NOT NULL,
    base_version INTEGER NOT NULL,
    flagged TEXT NOT NULL,
    state TEXT NOT NULL,
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL,
    findings INTEGER NOT NULL DEFAULT 1,
    window_from_seq INTEGER NOT NULL,
    window_to_seq INTEGER NOT NULL,
    t_h REAL NOT NULL,
    elements TEXT NOT NULL,
    base_model TEXT NOT NULL,
    applied_version INTEGER,
    run_id TEXT NOT NULL DEFAULT '',
    UNIQUE (plant, run_id, base_version, flagged)
);
CREATE TABLE evidence (
    proposal_id TEXT NOT NULL REFERENCES proposals(id),
    window_to_seq INTEGER NOT NULL,
    created_at REAL NOT NULL,
    detection TEXT NOT NULL,
    update_result TEXT NOT NULL,
    PRIMARY KEY (proposal_id, window_to_seq)
);
CREATE TABLE decisions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    proposal_id TEXT NOT NULL REFERENCES proposals(id),
    action TEXT NOT NULL,
    who TEXT NOT NULL,
    at REAL NOT NULL,
    note TEXT NOT NULL DEFAULT ''
);
CREATE TABLE verdicts (
    plant TEXT NOT NULL,
    model_version INTEGER NOT NULL,
    window_to_seq INTEGER NOT NULL,
    window_from_seq INTEGER NOT NULL,
    t_h REAL NOT NULL,
    status TEXT NOT NULL,
    flagged TEXT NOT NULL,
    body TEXT NOT NULL,
    created_at REAL NOT NULL,
    run_id TEXT NOT NULL DEFAULT '',
    PRIMARY KEY (plant, run_id, model_version, window_to_seq)
);
CREATE TABLE model_versions (
    plant TEXT NOT NULL,
    version INTEGER NOT NULL,
    active_from_seq INTEGER NOT NULL,
    proposal_id TEXT,
    model TEXT NOT NULL,
    seen_at REAL NOT NULL,
    run_id TEXT NOT NULL DEFAULT '',
    PRIMARY KEY (plant, run_id, version)
);
CREATE TABLE resume (
    plant TEXT NOT NULL,
    last_seq INTEGER NOT NULL,
    last_analysed_seq INTEGER NOT NULL,
    updated_at REAL NOT NULL,
    run_id TEXT NOT NULL DEFAULT '',
    PRIMARY KEY (plant, run_id)
);
"""
    + PLAN_TABLES
    + ";\n"
)

MIGRATE_1_TO_2 = [
    (name, f"INSERT INTO {name}_v2 SELECT *, '' FROM {name}")
    for name in ("proposals", "verdicts", "model_versions", "resume")
]
"""Per table: rows of a version-1 store copied into the version-2 table (run ``''``)."""


def proposal_id(plant: str, base_version: int, flagged: Sequence[str], run_id: str = "") -> str:
    """The deterministic id of a finding: a short hash of its natural key."""
    key = f"{plant}\x00{base_version}\x00{','.join(sorted(flagged))}"
    if run_id:  # a run's own proposals (no run: the ids of a version-1 store)
        key += f"\x00{run_id}"
    return "p" + hashlib.sha256(key.encode()).hexdigest()[:10]


@dataclass(frozen=True)
class Proposal:
    """One row of ``proposals`` with its JSON columns decoded."""

    id: str
    plant: str
    base_version: int
    flagged: list[str]
    state: str
    created_at: float
    updated_at: float
    findings: int
    window_from_seq: int
    window_to_seq: int
    t_h: float
    elements: dict[str, Any]
    base_model: dict[str, Any]
    applied_version: int | None
    run_id: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "plant": self.plant,
            "base_version": self.base_version,
            "flagged": self.flagged,
            "state": self.state,
            "created_at": self.created_at,
            "updated_at": self.updated_at,
            "findings": self.findings,
            "window": {"from_seq": self.window_from_seq, "to_seq": self.window_to_seq},
            "t_h": self.t_h,
            "elements": self.elements,
            "applied_version": self.applied_version,
            "run_id": self.run_id,
        }


def proposal_from_row(row: sqlite3.Row) -> Proposal:
    return Proposal(
        id=row["id"],
        plant=row["plant"],
        base_version=row["base_version"],
        flagged=row["flagged"].split(",") if row["flagged"] else [],
        state=row["state"],
        created_at=row["created_at"],
        updated_at=row["updated_at"],
        findings=row["findings"],
        window_from_seq=row["window_from_seq"],
        window_to_seq=row["window_to_seq"],
        t_h=row["t_h"],
        elements=json.loads(row["elements"]),
        base_model=json.loads(row["base_model"]),
        applied_version=row["applied_version"],
        run_id=row["run_id"],
    )
