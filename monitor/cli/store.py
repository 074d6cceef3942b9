"""CLI of the store for an operator: ``mpm store check`` and ``mpm store backup``.

``check`` opens the store read-only (it works while a daemon runs, and on a read-only
mount), runs SQLite's full integrity check and counts the rows; exit 0 when the store
is sound, 2 (one line naming the file) when it is not. ``backup`` writes a consistent
copy with SQLite's online backup, safe while the daemon writes.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from monitor.cli.service import add_state_dir, state_dir

__all__ = ["add_store_command"]


def _cmd_check(args: argparse.Namespace) -> int:
    from monitor.store.database import Store, StoreError
    from monitor.store.maintenance import counts, integrity

    with Store(state_dir(args), readonly=True) as store:
        problems = integrity(store)
        if problems:
            raise StoreError(f"{store.path}: damaged: {'; '.join(problems[:3])}")
        rows = counts(store)
        path = store.path
    if args.json:
        print(json.dumps({"path": str(path), "ok": True, "rows": rows}, indent=2))
    else:
        print(f"{path}: ok; " + ", ".join(f"{t} {n}" for t, n in rows.items()))
    return 0


def _cmd_backup(args: argparse.Namespace) -> int:
    from monitor.store.database import Store
    from monitor.store.maintenance import backup

    with Store(state_dir(args), readonly=True) as store:
        target = backup(store, args.dest)
        path = store.path
    print(f"backed up {path} to {target}")
    return 0


def add_store_command(subparsers: Any) -> None:
    """``mpm store check`` and ``mpm store backup DEST``."""
    p = subparsers.add_parser("store", help="check or back up the monitor's store")
    sub = p.add_subparsers(dest="store_command", required=True)
    c = sub.add_parser("check", help="integrity check and row counts (exit 2 if damaged)")
    c.add_argument("--json", action="store_true", help="print JSON")
    add_state_dir(c)
    c.set_defaults(func=_cmd_check)
    b = sub.add_parser("backup", help="a consistent copy of the store (safe while running)")
    b.add_argument("dest", help="new file, or a directory to write monitor.sqlite3 into")
    add_state_dir(b)
    b.set_defaults(func=_cmd_backup)
