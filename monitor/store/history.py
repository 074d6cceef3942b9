"""The store's record of what happened to each plant: model versions, verdicts, resume.

:class:`History` is part of :class:`~monitor.store.database.Store` (it uses the
store's connection and transactions): model versions the controller ran (recording
one applies the proposal it names and makes older pending proposals stale), the
verdicts published (once per window; a verdict whose window held conflicting samples
is withdrawn), and each plant's resume position; all of them per controller run.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Sequence
from contextlib import AbstractContextManager
from typing import TYPE_CHECKING, Any

__all__ = ["History"]


class History:
    """Model versions, verdicts and resume positions (mixed into the Store)."""

    if TYPE_CHECKING:

        def transaction(self) -> AbstractContextManager[sqlite3.Connection]: ...
        def _q(self, sql: str, args: Sequence[Any] = ()) -> sqlite3.Cursor: ...

    def latest_run(self, plant: str) -> str:
        """The run of the plant's most recently recorded model version (``''``: none)."""
        row = self._q(
            "SELECT run_id FROM model_versions WHERE plant = ? ORDER BY seen_at DESC LIMIT 1",
            (plant,),
        ).fetchone()
        return "" if row is None else str(row["run_id"])

    def _run(self, plant: str, run_id: str | None) -> str:
        return self.latest_run(plant) if run_id is None else run_id

    # -- model versions ------------------------------------------------------------

    def record_model(
        self,
        plant: str,
        version: int,
        active_from_seq: int,
        model: dict[str, Any],
        proposal: str | None = None,
        run_id: str = "",
    ) -> bool:
        """Record a controller model version (once); mark older pending proposals stale.

        A version published with a proposal id marks that proposal applied. The pending
        proposals of the plant's other runs are stale too (that controller run is over).
        Returns whether the version was new.
        """
        now = time.time()
        with self.transaction() as c:
            cur = c.execute(
                "INSERT INTO model_versions (plant, version, active_from_seq, proposal_id, "
                "model, seen_at, run_id) VALUES (?,?,?,?,?,?,?) ON CONFLICT DO NOTHING",
                (plant, version, active_from_seq, proposal, json.dumps(model), now, run_id),
            )
            new = cur.rowcount == 1
            if proposal is not None:
                cur = c.execute(
                    "UPDATE proposals SET state = 'applied', applied_version = ?, updated_at = ? "
                    "WHERE id = ? AND state IN ('approved', 'pending')",
                    (version, now, proposal),
                )
                if cur.rowcount == 1:
                    c.execute(
                        "INSERT INTO decisions (proposal_id, action, who, at, note) "
                        "VALUES (?, 'applied', 'controller', ?, ?)",
                        (proposal, now, f"controller model version {version}"),
                    )
            stale = c.execute(
                "SELECT id, run_id FROM proposals WHERE plant = ? AND state = 'pending' "
                "AND (run_id != ? OR base_version < ?)",
                (plant, run_id, version),
            ).fetchall()
            for row in stale:
                c.execute("UPDATE proposals SET state = 'stale' WHERE id = ?", (row["id"],))
                why = (
                    f"controller model is now version {version}"
                    if row["run_id"] == run_id
                    else f"the controller started a new run ({run_id or 'unnamed'})"
                )
                c.execute(
                    "INSERT INTO decisions (proposal_id, action, who, at, note) "
                    "VALUES (?, 'stale', 'monitor', ?, ?)",
                    (row["id"], now, why),
                )
        return new

    def current_version(self, plant: str, run_id: str | None = None) -> int | None:
        row = self._q(
            "SELECT MAX(version) AS v FROM model_versions WHERE plant = ? AND run_id = ?",
            (plant, self._run(plant, run_id)),
        ).fetchone()
        return None if row["v"] is None else int(row["v"])

    def model_versions(self, plant: str, run_id: str | None = None) -> list[dict[str, Any]]:
        rows = self._q(
            "SELECT version, active_from_seq, proposal_id, seen_at FROM model_versions "
            "WHERE plant = ? AND run_id = ? ORDER BY version",
            (plant, self._run(plant, run_id)),
        )
        return [dict(r) for r in rows]

    # -- verdicts and resume position ------------------------------------------------

    def record_verdict(self, plant: str, verdict: dict[str, Any], run_id: str = "") -> bool:
        """Keep a published verdict (once per window); returns whether it was new."""
        with self.transaction() as c:
            cur = c.execute(
                "INSERT INTO verdicts (plant, model_version, window_to_seq, window_from_seq, "
                "t_h, status, flagged, body, created_at, run_id) VALUES (?,?,?,?,?,?,?,?,?,?) "
                "ON CONFLICT DO NOTHING",
                (
                    plant,
                    int(verdict["model_version"]),
                    int(verdict["window"]["to_seq"]),
                    int(verdict["window"]["from_seq"]),
                    float(verdict["t_h"]),
                    str(verdict["status"]),
                    ",".join(verdict.get("flagged", [])),
                    json.dumps(verdict),
                    time.time(),
                    run_id,
                ),
            )
            return cur.rowcount == 1

    def withdraw(
        self,
        plant: str,
        version: int,
        to_seq: int,
        proposal: str | None,
        note: str,
        run_id: str = "",
    ) -> None:
        """Withdraw a verdict (its window held samples now in doubt) and, if still
        pending, the proposal filed from it; the decision row says why."""
        with self.transaction() as c:
            c.execute(
                "UPDATE verdicts SET status = 'withdrawn' "
                "WHERE plant = ? AND run_id = ? AND model_version = ? AND window_to_seq = ?",
                (plant, run_id, version, to_seq),
            )
            if proposal is not None:
                cur = c.execute(
                    "UPDATE proposals SET state = 'withdrawn', updated_at = ? "
                    "WHERE id = ? AND state = 'pending'",
                    (time.time(), proposal),
                )
                if cur.rowcount == 1:
                    c.execute(
                        "INSERT INTO decisions (proposal_id, action, who, at, note) "
                        "VALUES (?, 'withdrawn', 'monitor', ?, ?)",
                        (proposal, time.time(), note),
                    )

    def verdicts(self, plant: str, run_id: str | None = None) -> list[dict[str, Any]]:
        rows = self._q(
            "SELECT body FROM verdicts WHERE plant = ? AND run_id = ? "
            "ORDER BY model_version, window_to_seq",
            (plant, self._run(plant, run_id)),
        )
        return [json.loads(r["body"]) for r in rows]

    def save_resume(
        self, plant: str, last_seq: int, last_analysed_seq: int, run_id: str = ""
    ) -> None:
        with self.transaction() as c:
            c.execute(
                "INSERT INTO resume (plant, last_seq, last_analysed_seq, updated_at, run_id) "
                "VALUES (?,?,?,?,?) ON CONFLICT (plant, run_id) DO UPDATE SET "
                "last_seq = excluded.last_seq, last_analysed_seq = excluded.last_analysed_seq, "
                "updated_at = excluded.updated_at",
                (plant, last_seq, last_analysed_seq, time.time(), run_id),
            )

    def resume(self, plant: str, run_id: str | None = None) -> dict[str, int] | None:
        """Where the analysis of this run of the plant got to (``None``: a new run)."""
        row = self._q(
            "SELECT last_seq, last_analysed_seq FROM resume WHERE plant = ? AND run_id = ?",
            (plant, self._run(plant, run_id)),
        ).fetchone()
        return None if row is None else {k: int(row[k]) for k in ("last_seq", "last_analysed_seq")}
