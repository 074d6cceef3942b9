"""Opening the monitor's store file safely: refuse what is not a whole monitor store.

SQLite takes an empty file for a new database and only notices a damaged one when a
query reaches the damage, so a store truncated to 0 bytes would silently become a new
empty store (proposals and audit trail gone) and a half-written one would fail later
with a bare ``DatabaseError``. :func:`connect` looks first: a file that exists must be
an SQLite file whose pages pass ``PRAGMA quick_check`` and whose tables are the
monitor's; anything else is refused with one line naming the file and what to do.

A read-only store (a read-only mount, a copy kept for an audit) is opened with
``mode=ro``; when SQLite cannot even create the WAL index next to it, it is opened
``immutable`` (nothing else can be writing a file on a read-only mount).
"""

from __future__ import annotations

import os
import sqlite3
import uuid
from collections.abc import Callable
from pathlib import Path

from monitor.errors import MpmError

__all__ = [
    "APPLICATION_ID",
    "StoreError",
    "StoreIOError",
    "check_file",
    "check_schema",
    "connect",
    "create_new",
    "named",
]

APPLICATION_ID = 0x4D504D31  # "MPM1" in the header: a monitor store, not another program's
HEADER = b"SQLite format 3\x00"
ADVICE = (
    "restore it from a backup (`mpm store backup` makes one) or move it aside to start "
    "an empty store"
)


class StoreError(MpmError):
    """The store cannot do what was asked (unknown id, refused transition, bad file)."""


class StoreIOError(StoreError):
    """The store file could not be read or written (disk full, read-only, I/O error)."""


def named(path: Path, err: BaseException) -> StoreIOError:
    """``err`` (an SQLite or OS error) as a :class:`StoreIOError` naming ``path``."""
    return StoreIOError(f"{path}: {type(err).__name__}: {err}")


def check_file(path: Path) -> None:
    """Refuse an existing ``path`` that is not an SQLite file (empty, garbage, cut short).

    A missing file is fine (a new store is created). Raises :class:`StoreError`.
    """
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return
    except OSError as err:
        raise named(path, err) from err
    if size == 0:
        raise StoreError(f"{path}: empty file (0 bytes), not a monitor store; {ADVICE}")
    try:
        with path.open("rb") as f:
            head = f.read(100)
    except OSError as err:
        raise named(path, err) from err
    if not head.startswith(HEADER) or len(head) < 100:
        raise StoreError(f"{path}: not an SQLite database (garbage or cut short); {ADVICE}")


def create_new(path: Path, init: Callable[[sqlite3.Connection], None]) -> None:
    """Create the store at ``path`` whole, if there is none: built aside, then linked in.

    SQLite creates a database file empty and fills it on the first write, so a second
    process opening the path meanwhile would find a 0-byte file, which :func:`check_file`
    rightly refuses. Built under a temporary name (``init`` makes its tables) and
    hard-linked into place, the store appears complete or not at all; a process that
    loses the race to create it uses the winner's.
    """
    if path.exists():
        return
    tmp = path.with_name(f".{path.name}.new-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        conn = sqlite3.connect(tmp, isolation_level=None)
        try:
            conn.execute("PRAGMA journal_mode=WAL")
            init(conn)
        finally:
            conn.close()  # the last connection: the WAL is checkpointed and removed
        try:
            os.link(tmp, path)
        except FileExistsError:
            pass  # another process created it first
        except OSError:  # no hard links here: a rename (it could replace a racing twin)
            if not path.exists():
                os.replace(tmp, path)
    except (OSError, sqlite3.Error) as err:
        raise named(path, err) from err
    finally:
        for leftover in (tmp, tmp.with_name(tmp.name + "-wal"), tmp.with_name(tmp.name + "-shm")):
            leftover.unlink(missing_ok=True)


def connect(path: Path, *, readonly: bool = False) -> sqlite3.Connection:
    """A connection to ``path`` after :func:`check_file`, its pages checked.

    Raises :class:`StoreError` (naming ``path``) for a corrupt or truncated file.
    """
    check_file(path)
    if readonly:
        conn = _open_readonly(path)
    else:
        try:
            conn = sqlite3.connect(
                path, timeout=10.0, isolation_level=None, check_same_thread=False
            )
        except sqlite3.Error as err:
            raise named(path, err) from err
    try:
        result = conn.execute("PRAGMA quick_check").fetchone()[0]
    except sqlite3.DatabaseError as err:
        conn.close()
        raise StoreError(f"{path}: the store file is damaged ({err}); {ADVICE}") from err
    if result != "ok":
        conn.close()
        raise StoreError(f"{path}: the store file is damaged ({result}); {ADVICE}")
    conn.row_factory = sqlite3.Row
    return conn


def _open_readonly(path: Path) -> sqlite3.Connection:
    if not path.exists():
        raise StoreError(f"{path}: no store here (nothing to read)")
    last: sqlite3.Error | None = None
    for query in ("mode=ro", "immutable=1"):
        conn: sqlite3.Connection | None = None
        try:
            conn = sqlite3.connect(
                f"{path.resolve().as_uri()}?{query}",
                uri=True,
                timeout=10.0,
                isolation_level=None,
                check_same_thread=False,
            )
            conn.execute("SELECT count(*) FROM sqlite_master").fetchone()
            return conn
        except sqlite3.OperationalError as err:  # cannot open the WAL index: immutable
            last = err
            if conn is not None:  # closed now, not when a reference cycle is collected
                conn.close()
        except sqlite3.DatabaseError as err:
            if conn is not None:
                conn.close()
            raise StoreError(f"{path}: the store file is damaged ({err}); {ADVICE}") from err
    assert last is not None
    raise named(path, last)


def table_names() -> set[str]:
    """The tables of a monitor store."""
    from monitor.store.schema import SCHEMA

    return {
        stmt.split("(")[0].split()[-1]
        for stmt in SCHEMA.split(";")
        if stmt.strip().startswith("CREATE TABLE")
    }


def _expected_tables(version: int) -> set[str]:
    """The tables a store of schema ``version`` has (schema 3 added the plan tables)."""
    if version >= 3:
        return table_names()
    return table_names() - {"plans", "plan_decisions"}


def check_schema(conn: sqlite3.Connection, path: Path, *, readonly: bool) -> int:
    """The store's schema version (0: a new, empty file), after refusing another
    program's database or an unknown version. Raises :class:`StoreError` naming ``path``."""
    from monitor.store.schema import SCHEMA_VERSION

    try:
        app = int(conn.execute("PRAGMA application_id").fetchone()[0])
        version = int(conn.execute("PRAGMA user_version").fetchone()[0])
        have = {
            str(r[0])
            for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")
            if not str(r[0]).startswith("sqlite_")
        }
    except sqlite3.Error as err:
        raise named(path, err) from err
    why = None
    if app not in (0, APPLICATION_ID):
        why = f"its application id {app:#x} is another program's"
    elif have and not _expected_tables(version) <= have:
        why = f"its tables ({', '.join(sorted(have)[:5])}) are not a monitor store's"
    elif version == 0 and have:
        why = "it has tables but no monitor schema version"
    if why is not None:
        raise StoreError(f"{path}: not a monitor store ({why}); give another --state-dir")
    if version == 1 and readonly:
        raise StoreError(
            f"{path}: schema version 1; start mpm monitor on it once to bring it to "
            f"version {SCHEMA_VERSION} (its rows are kept)"
        )
    if version not in (0, 1, 2, SCHEMA_VERSION):
        raise StoreError(
            f"{path}: schema version {version}, this mpm-monitor knows "
            f"{SCHEMA_VERSION}; use a matching version or another --state-dir"
        )
    if version == 0 and readonly:
        raise StoreError(f"{path}: an empty database, not a monitor store")
    return version
