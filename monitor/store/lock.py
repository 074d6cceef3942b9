"""One monitor per state directory: an advisory lock naming its holder.

Two monitors on one store would both analyse the same plants and file the same
proposals twice. ``mpm monitor`` therefore takes ``monitor.lock`` in the state
directory before anything else: exclusively when it runs alone, shared when it is a
member of a group (``--member NAME --group G``: the members split the plants between
them, so they may share a store; members of another group may not). The lock is
``flock(2)``: the kernel drops it when the process dies, so a crashed monitor never
leaves a stale lock behind. The file holds the holder's identity (monitor id, host,
pid, state dir, start time) so a refused monitor can say who holds the directory.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from pathlib import Path
from typing import IO, Any

from monitor.errors import MpmError

__all__ = ["LOCK_NAME", "StateDirHeld", "StateDirLock"]

LOCK_NAME = "monitor.lock"


class StateDirHeld(MpmError):
    """Another monitor holds the state directory (the message names it)."""


def _describe(holder: dict[str, Any]) -> str:
    who = f"monitor {holder.get('monitor') or '?'}"
    if holder.get("group"):
        who += f" (member {holder.get('member')} of group {holder['group']})"
    since = holder.get("started")
    when = time.strftime(" since %H:%M:%SZ", time.gmtime(since)) if since else ""
    return f"{who}, pid {holder.get('pid', '?')} on {holder.get('host', '?')}{when}"


class StateDirLock:
    """The state directory's lock, held from :meth:`acquire` to :meth:`release`.

    Parameters
    ----------
    state_dir : the monitor's state directory (created if missing).
    group : the monitor group of a member (``None``: a monitor on its own).
    member : the member's name in ``group``.
    """

    def __init__(self, state_dir: Path, *, group: str | None = None, member: str | None = None):
        self.dir = Path(state_dir)
        self.path = self.dir / LOCK_NAME
        self.group = group
        self.member = member
        self._file: IO[str] | None = None
        self._group_file: IO[str] | None = None
        self.identity: dict[str, Any] = {
            "monitor": None,
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "state_dir": str(self.dir.resolve()),
            "started": time.time(),
            "group": group,
            "member": member,
        }

    def _holders(self) -> list[dict[str, Any]]:
        found: list[dict[str, Any]] = []
        for path in sorted(self.dir.glob(f"{LOCK_NAME}*")):
            try:
                text = path.read_text(encoding="utf-8")
                found.extend(json.loads(line) for line in text.splitlines() if line.strip())
            except (OSError, ValueError):
                continue
        return found

    def _refuse(self, extra: str = "") -> StateDirHeld:
        holders = self._holders() or [{}]
        named = "; ".join(_describe(h) for h in holders[-3:])
        hint = (
            "stop it, give this monitor another --state-dir, or run the monitors as "
            "members of one group (--member NAME --group G)"
        )
        return StateDirHeld(f"{self.dir}: state directory held by {named}{extra}; {hint}")

    def acquire(self) -> None:
        """Take the lock at once or raise :class:`StateDirHeld` naming the holder."""
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            f = open(self.path, "a+", encoding="utf-8")  # noqa: SIM115 (held until release)
        except OSError as err:
            raise MpmError(f"{self.path}: cannot open the state directory's lock: {err}") from err
        mode = fcntl.LOCK_SH if self.group else fcntl.LOCK_EX
        try:
            fcntl.flock(f, mode | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            raise self._refuse() from None
        if self.group:
            self._group_file = self._join_group(f)
        self._file = f
        self._write()

    def _join_group(self, main: IO[str]) -> IO[str]:
        """Shared lock on this group's file; refused while another group's is held."""
        for other in self.dir.glob(f"{LOCK_NAME}.group-*"):
            if other.name == f"{LOCK_NAME}.group-{self.group}":
                continue
            with open(other, "a+", encoding="utf-8") as probe:
                try:
                    fcntl.flock(probe, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    main.close()
                    theirs = other.name.split("group-", 1)[1]
                    raise self._refuse(f" (another group: {theirs})") from None
                fcntl.flock(probe, fcntl.LOCK_UN)
        g = open(self.dir / f"{LOCK_NAME}.group-{self.group}", "a+", encoding="utf-8")  # noqa: SIM115
        fcntl.flock(g, fcntl.LOCK_SH)
        return g

    def _write(self) -> None:
        """The holder's identity in the lock file (one line per member in a group)."""
        f = self._group_file or self._file
        if f is None:
            return
        line = json.dumps(self.identity) + "\n"
        if self._group_file is None:
            f.seek(0)
            f.truncate()
        f.write(line)
        f.flush()

    def name_monitor(self, monitor_id: str) -> None:
        """Record the daemon's id once it has one."""
        self.identity["monitor"] = monitor_id
        if self._group_file is None:
            self._write()
        else:
            self._rewrite_group()

    def _rewrite_group(self) -> None:
        assert self._group_file is not None
        self._group_file.seek(0)
        lines = [json.loads(x) for x in self._group_file.read().splitlines() if x.strip()]
        kept = [h for h in lines if h.get("pid") != self.identity["pid"]]
        self._group_file.seek(0)
        self._group_file.truncate()
        for h in [*kept, self.identity]:
            self._group_file.write(json.dumps(h) + "\n")
        self._group_file.flush()

    def release(self) -> None:
        """Drop the lock (also dropped by the kernel if the process dies)."""
        for f in (self._group_file, self._file):
            if f is not None:
                f.close()
        self._file = self._group_file = None

    def __enter__(self) -> StateDirLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
