"""What an operator does to a store file: check it whole, count it, back it up.

``mpm store check`` and ``mpm store backup`` (:mod:`monitor.cli.store`) call these.
A backup uses SQLite's online backup, so it is consistent while a daemon writes.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

from monitor.store.database import Store
from monitor.store.opening import StoreError, named, table_names
from monitor.store.schema import DB_NAME

__all__ = ["backup", "counts", "integrity"]


def integrity(store: Store) -> list[str]:
    """Problems a full ``PRAGMA integrity_check`` finds (empty: the file is sound)."""
    try:
        found = [str(r[0]) for r in store.conn.execute("PRAGMA integrity_check").fetchall()]
    except sqlite3.Error as err:
        raise named(store.path, err) from err
    return [] if found == ["ok"] else found


def counts(store: Store) -> dict[str, int]:
    """Rows per table."""
    out = {}
    for table in sorted(table_names()):
        try:
            out[table] = int(store.conn.execute(f"SELECT count(*) FROM {table}").fetchone()[0])
        except sqlite3.Error as err:
            raise named(store.path, err) from err
    return out


def backup(store: Store, dest: str | Path) -> Path:
    """A consistent copy of ``store`` at ``dest`` (a new file, or a directory to put it in)."""
    target = Path(dest)
    if target.is_dir():
        target = target / DB_NAME
    if target.exists():
        raise StoreError(f"{target}: exists already; give a new file name")
    try:
        out = sqlite3.connect(target)
        try:
            store.conn.backup(out)
        finally:
            out.close()
    except sqlite3.Error as err:
        target.unlink(missing_ok=True)
        raise StoreError(f"{target}: cannot write the backup of {store.path}: {err}") from err
    return target
