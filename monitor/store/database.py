"""The monitor's SQLite store: proposals, evidence, decisions, verdicts, model versions.

One file (``monitor.sqlite3``) under a state directory, shared by the daemon (one
writer connection) and the CLI (``mpm proposals``, ``approve``, ...), in WAL mode with
a busy timeout so readers and the writer do not block each other, ``synchronous=FULL``
so a committed finding survives a power cut. The schema version is ``PRAGMA
user_version``; an unknown version is refused rather than guessed at, and a file that
is not a whole monitor store is refused by name before use (:mod:`.opening`). Every
SQLite error is raised as :class:`StoreIOError` naming the file. Model versions,
verdicts and resume positions are :mod:`.history`.

Idempotency. A proposal's natural key is ``(plant, base model version, sorted flagged
set)`` and its id is derived from that key, so replaying the same window after a
restart refreshes the same row (``INSERT ... ON CONFLICT DO UPDATE``) instead of
filing a second one; only a *pending* proposal takes the new evidence (a *withdrawn*
one, whose window held conflicting samples, is refiled by a later finding). Evidence and
verdicts are keyed by the window they came from, so a replay adds nothing twice.
Approval and rejection are guarded state transitions (``UPDATE ... WHERE state =
'pending'``) written in one transaction with the decision row (who, when, note).
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

from monitor.store.history import History
from monitor.store.opening import (
    APPLICATION_ID,
    StoreError,
    StoreIOError,
    check_schema,
    connect,
    create_new,
    named,
)
from monitor.store.schema import (
    DB_NAME,
    MIGRATE_1_TO_2,
    PLAN_TABLES,
    PROPOSAL_STATES,
    SCHEMA,
    SCHEMA_VERSION,
    Proposal,
    proposal_from_row,
    proposal_id,
)

__all__ = [
    "DB_NAME",
    "PROPOSAL_STATES",
    "SCHEMA_VERSION",
    "Proposal",
    "Store",
    "StoreError",
    "StoreIOError",
    "default_state_dir",
    "proposal_id",
]


def default_state_dir() -> Path:
    """The user's data directory for mpm-monitor (``platformdirs``)."""
    import platformdirs

    return Path(platformdirs.user_data_dir("mpm-monitor", appauthor=False))


class Store(History):
    """A connection to the state directory's database (created on first use).

    Each process opens its own; all writes go through short ``BEGIN IMMEDIATE``
    transactions, so the daemon and the CLI can write the same file.
    """

    def __init__(self, state_dir: str | Path, *, readonly: bool = False) -> None:
        self.dir = Path(state_dir)
        self.path = self.dir / DB_NAME
        self.readonly = readonly
        if readonly:
            self.conn = connect(self.path, readonly=True)
            try:
                check_schema(self.conn, self.path, readonly=True)
            except BaseException:
                self.conn.close()
                raise
            return
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise StoreError(f"{self.dir}: cannot create the state directory: {err}") from err
        create_new(self.path, _create_tables)
        self.conn = connect(self.path)
        try:
            self.conn.execute("PRAGMA journal_mode=WAL")
            self.conn.execute("PRAGMA busy_timeout=10000")
            self.conn.execute("PRAGMA foreign_keys=ON")
            # FULL: a committed finding survives a power cut, not only a crash of the
            # process (NORMAL in WAL mode may lose the last commits on power loss).
            self.conn.execute("PRAGMA synchronous=FULL")
            self._migrate()
        except sqlite3.Error as err:
            self.conn.close()
            raise named(self.path, err) from err
        except BaseException:
            self.conn.close()
            raise

    def _migrate(self) -> None:
        version = check_schema(self.conn, self.path, readonly=False)
        if version == 0:  # an empty database made by other means: give it the tables
            with self.transaction() as c:
                _tables(c)
        elif version in (1, 2):
            with self.transaction() as c:
                if version == 1:
                    self._migrate_1_to_2()
                _add_plan_tables(c)

    def _q(self, sql: str, args: Sequence[Any] = ()) -> sqlite3.Cursor:
        """A read, its SQLite errors naming the file."""
        try:
            return self.conn.execute(sql, args)
        except sqlite3.Error as err:
            raise named(self.path, err) from err

    def _migrate_1_to_2(self) -> None:
        """Rebuild the four per-plant tables with a run id (``''`` for the old rows).

        Foreign keys are off meanwhile (a table is dropped and its copy renamed in its
        place; ``PRAGMA foreign_keys`` does nothing inside a transaction), then checked.
        """
        self.conn.execute("COMMIT")
        self.conn.execute("PRAGMA foreign_keys=OFF")
        self.conn.execute("BEGIN IMMEDIATE")
        tables = {
            stmt.split("(", 1)[0].split()[-1]: stmt
            for stmt in SCHEMA.split(";")
            if stmt.strip().startswith("CREATE TABLE")
        }
        for name, copy in MIGRATE_1_TO_2:
            self.conn.execute(tables[name].replace(f"TABLE {name} (", f"TABLE {name}_v2 (", 1))
            self.conn.execute(copy)
            self.conn.execute(f"DROP TABLE {name}")
            self.conn.execute(f"ALTER TABLE {name}_v2 RENAME TO {name}")
        if self.conn.execute("PRAGMA foreign_key_check").fetchall():
            raise StoreError(f"{self.path}: the migration to schema 2 broke a reference")
        self.conn.execute("PRAGMA user_version=2")  # then 3, in the caller's transaction
        self.conn.execute("COMMIT")
        self.conn.execute("PRAGMA foreign_keys=ON")
        self.conn.execute("BEGIN IMMEDIATE")  # the caller's transaction commits this one

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """``BEGIN IMMEDIATE`` ... ``COMMIT`` (rolled back on an exception).

        An SQLite error (disk full, read-only file, I/O error) is raised as
        :class:`StoreIOError` naming the file; nothing of the transaction is kept.
        """
        try:
            self.conn.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as err:
            raise named(self.path, err) from err
        try:
            yield self.conn
            self.conn.execute("COMMIT")
        except BaseException as err:
            if self.conn.in_transaction:
                with suppress(sqlite3.Error):
                    self.conn.execute("ROLLBACK")
            if isinstance(err, sqlite3.Error):
                raise named(self.path, err) from err
            raise

    # -- proposals ---------------------------------------------------------------

    def upsert_proposal(
        self,
        *,
        plant: str,
        base_version: int,
        flagged: Sequence[str],
        window: tuple[int, int],
        t_h: float,
        elements: dict[str, Any],
        base_model: dict[str, Any],
        detection: dict[str, Any],
        update: dict[str, Any],
        run_id: str = "",
    ) -> tuple[Proposal, bool]:
        """File a finding, or refresh the pending proposal with the same natural key.

        Returns the proposal and whether it was created. A proposal that is no longer
        pending (approved, rejected, stale, ...) keeps its parameters; the repeated
        finding only counts in ``findings``.
        """
        pid = proposal_id(plant, base_version, flagged, run_id)
        key = ",".join(sorted(flagged))
        now = time.time()
        with self.transaction() as c:
            existed = c.execute("SELECT state FROM proposals WHERE id = ?", (pid,)).fetchone()
            c.execute(
                """INSERT INTO proposals (id, plant, base_version, flagged, state, created_at,
                       updated_at, window_from_seq, window_to_seq, t_h, elements, base_model,
                       run_id)
                   VALUES (?, ?, ?, ?, 'pending', ?, ?, ?, ?, ?, ?, ?, ?)
                   ON CONFLICT (id) DO UPDATE SET
                       findings = findings + (excluded.window_to_seq > window_to_seq),
                       state = CASE WHEN state = 'withdrawn'
                           AND excluded.window_to_seq > window_to_seq
                           THEN 'pending' ELSE state END,
                       updated_at = CASE WHEN state IN ('pending', 'withdrawn')
                           AND excluded.window_to_seq > window_to_seq
                           THEN excluded.updated_at ELSE updated_at END,
                       elements = CASE WHEN state IN ('pending', 'withdrawn')
                           AND excluded.window_to_seq > window_to_seq
                           THEN excluded.elements ELSE elements END,
                       t_h = CASE WHEN state IN ('pending', 'withdrawn')
                           AND excluded.window_to_seq > window_to_seq
                           THEN excluded.t_h ELSE t_h END,
                       window_from_seq = CASE WHEN state IN ('pending', 'withdrawn')
                           AND excluded.window_to_seq > window_to_seq
                           THEN excluded.window_from_seq ELSE window_from_seq END,
                       window_to_seq = CASE WHEN state IN ('pending', 'withdrawn')
                           AND excluded.window_to_seq > window_to_seq
                           THEN excluded.window_to_seq ELSE window_to_seq END""",
                (
                    pid,
                    plant,
                    base_version,
                    key,
                    now,
                    now,
                    window[0],
                    window[1],
                    t_h,
                    json.dumps(elements),
                    json.dumps(base_model),
                    run_id,
                ),
            )
            c.execute(
                """INSERT INTO evidence (proposal_id, window_to_seq, created_at, detection,
                       update_result) VALUES (?, ?, ?, ?, ?)
                   ON CONFLICT DO NOTHING""",
                (pid, window[1], now, json.dumps(detection), json.dumps(update)),
            )
            state = c.execute("SELECT state FROM proposals WHERE id = ?", (pid,)).fetchone()
            refiled = (
                existed is not None and existed["state"] == "withdrawn" and state[0] == "pending"
            )
            if not existed or refiled:  # a withdrawn finding found again on clean rows
                c.execute(
                    "INSERT INTO decisions (proposal_id, action, who, at, note) "
                    "VALUES (?, ?, 'monitor', ?, ?)",
                    (
                        pid,
                        "refiled" if refiled else "filed",
                        now,
                        f"flagged {key} against model version {base_version}",
                    ),
                )
        return self.proposal(pid), not existed

    def proposal(self, pid: str) -> Proposal:
        row = self._q("SELECT * FROM proposals WHERE id = ?", (pid,)).fetchone()
        if row is None:
            raise StoreError(f"no proposal {pid!r} in {self.path}")
        return proposal_from_row(row)

    def proposals(self, *, plant: str | None = None, all_states: bool = False) -> list[Proposal]:
        """Pending proposals (or every proposal with ``all_states``), newest first."""
        sql = "SELECT * FROM proposals WHERE 1=1"
        args: list[Any] = []
        if plant is not None:
            sql += " AND plant = ?"
            args.append(plant)
        if not all_states:
            sql += " AND state = 'pending'"
        sql += " ORDER BY created_at DESC, id"
        return [proposal_from_row(r) for r in self._q(sql, args)]

    def evidence(self, pid: str) -> list[dict[str, Any]]:
        rows = self._q(
            "SELECT * FROM evidence WHERE proposal_id = ? ORDER BY window_to_seq", (pid,)
        )
        return [
            {
                "window_to_seq": r["window_to_seq"],
                "created_at": r["created_at"],
                "detection": json.loads(r["detection"]),
                "update": json.loads(r["update_result"]),
            }
            for r in rows
        ]

    def decisions(self, pid: str | None = None) -> list[dict[str, Any]]:
        """The audit trail (one proposal's, or all), oldest first."""
        sql = "SELECT * FROM decisions"
        args: tuple[Any, ...] = ()
        if pid is not None:
            sql += " WHERE proposal_id = ?"
            args = (pid,)
        rows = self._q(sql + " ORDER BY id", args)
        return [
            {k: r[k] for k in ("id", "proposal_id", "action", "who", "at", "note")} for r in rows
        ]

    def transition(
        self,
        pid: str,
        *,
        to: str,
        who: str,
        note: str = "",
        allowed_from: Sequence[str] = ("pending",),
        action: str | None = None,
        applied_version: int | None = None,
    ) -> Proposal:
        """Move a proposal to state ``to`` if it is in one of ``allowed_from``.

        The guarded update and the decision row are one transaction; a refused
        transition raises :class:`StoreError` saying what state the proposal is in.
        """
        if to not in PROPOSAL_STATES:
            raise ValueError(f"unknown proposal state {to!r}")
        marks = ",".join("?" for _ in allowed_from)
        with self.transaction() as c:
            cur = c.execute(
                f"UPDATE proposals SET state = ?, updated_at = ?, "
                f"applied_version = COALESCE(?, applied_version) "
                f"WHERE id = ? AND state IN ({marks})",
                (to, time.time(), applied_version, pid, *allowed_from),
            )
            if cur.rowcount != 1:
                row = c.execute("SELECT state FROM proposals WHERE id = ?", (pid,)).fetchone()
                if row is None:
                    raise StoreError(f"no proposal {pid!r} in {self.path}")
                raise StoreError(
                    f"proposal {pid} is {row['state']}, not {' or '.join(allowed_from)}: "
                    f"cannot {action or to} it"
                )
            c.execute(
                "INSERT INTO decisions (proposal_id, action, who, at, note) VALUES (?,?,?,?,?)",
                (pid, action or to, who, time.time(), note),
            )
        return self.proposal(pid)


def _tables(conn: sqlite3.Connection) -> None:
    for stmt in SCHEMA.split(";"):
        if stmt.strip():
            conn.execute(stmt)
    conn.execute(f"PRAGMA application_id={APPLICATION_ID}")
    conn.execute(f"PRAGMA user_version={SCHEMA_VERSION}")


def _add_plan_tables(conn: sqlite3.Connection) -> None:
    """Schema 2 to 3: the excitation plan tables (no existing row changes)."""
    for stmt in PLAN_TABLES.split(";"):
        if stmt.strip():
            conn.execute(stmt)
    conn.execute(f"PRAGMA user_version={SCHEMA_VERSION}")


def _create_tables(conn: sqlite3.Connection) -> None:
    """A new store's tables, in one transaction (:func:`~.opening.create_new`)."""
    conn.execute("BEGIN IMMEDIATE")
    _tables(conn)
    conn.execute("COMMIT")
