"""The monitor's signed envelope of each proposal, kept beside the proposal in the store.

The daemon signs a proposal each time it files or refreshes it and keeps the latest
envelope here; ``mpm approve`` verifies it and signs its approval over its exact bytes.
The table is made on the first write (``CREATE TABLE IF NOT EXISTS``), so a store made
by an older version gains it without a migration and a read-only store is only read.
"""

from __future__ import annotations

import sqlite3
import time

from monitor.store.database import Store

__all__ = ["proposal_envelope", "save_proposal_envelope"]

_TABLE = """CREATE TABLE IF NOT EXISTS signed_proposals (
    proposal_id TEXT PRIMARY KEY REFERENCES proposals(id),
    envelope BLOB NOT NULL,
    key_id TEXT NOT NULL,
    signed_at REAL NOT NULL
)"""


def save_proposal_envelope(store: Store, proposal_id: str, envelope: bytes, key_id: str) -> None:
    """Keep ``envelope`` as the signed form of ``proposal_id`` (replacing an older one)."""
    with store.transaction() as c:
        c.execute(_TABLE)
        c.execute(
            "INSERT INTO signed_proposals (proposal_id, envelope, key_id, signed_at) "
            "VALUES (?, ?, ?, ?) ON CONFLICT (proposal_id) DO UPDATE SET "
            "envelope = excluded.envelope, key_id = excluded.key_id, "
            "signed_at = excluded.signed_at",
            (proposal_id, envelope, key_id, time.time()),
        )


def proposal_envelope(store: Store, proposal_id: str) -> bytes | None:
    """The signed envelope of ``proposal_id``, ``None`` if no monitor signed it."""
    try:
        row = store.conn.execute(
            "SELECT envelope FROM signed_proposals WHERE proposal_id = ?", (proposal_id,)
        ).fetchone()
    except sqlite3.OperationalError as err:
        if "no such table" in str(err):
            return None
        raise
    return None if row is None else bytes(row[0])
