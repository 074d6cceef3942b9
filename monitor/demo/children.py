"""Child processes of ``mpm demo`` and the live benchmarks: real ``mpm`` commands.

:class:`Child` runs ``python -m monitor.cli ARGS`` with BLAS capped at one thread,
reads its stdout JSON lines on a thread (:class:`~monitor.demo.json_lines.JsonLines`:
each line is kept and handed to an optional callback) and keeps its stderr in a file
for error messages. Every wait is bounded and fails with a message naming the command
and its last stderr lines; :meth:`Child.stop` ends it (SIGTERM, then SIGKILL) and is
safe to call twice.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from typing import Any

from monitor.demo.json_lines import JsonLines
from monitor.errors import MpmError

__all__ = ["Child", "ChildError", "free_endpoint", "stop_all"]


class ChildError(MpmError):
    """A child process did not answer in time or exited too early."""


def free_endpoint() -> str:
    """A TCP endpoint on 127.0.0.1 whose port was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class Child:
    """``mpm ARGS`` as a subprocess; its JSON lines arrive in :attr:`lines`.

    Parameters
    ----------
    name : short label for messages (``sim``, ``monitor``, ``router``).
    args : arguments after ``mpm``.
    on_line : called on the reader thread with each parsed line (must not block).
    module : the module run with ``python -m`` (``monitor.cli`` is ``mpm``).
    """

    def __init__(
        self,
        name: str,
        args: Sequence[str],
        on_line: Callable[[dict[str, Any]], None] | None = None,
        *,
        module: str = "monitor.cli",
    ) -> None:
        self.name = name
        self.args = list(args)
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        env["MKL_NUM_THREADS"] = "1"
        self._stderr = tempfile.TemporaryFile("w+")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", module, *self.args],
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            stdin=subprocess.DEVNULL,
            text=True,
            env=env,
        )
        assert self.proc.stdout is not None
        self.lines = JsonLines(self.proc.stdout, on_line, name=f"mpm-demo-{name}")

    def stderr_tail(self, n: int = 15) -> str:
        """The last ``n`` lines the child wrote on stderr."""
        try:
            self._stderr.seek(0)
            lines = self._stderr.read().splitlines()
        except (OSError, ValueError):
            return ""
        return "\n".join(lines[-n:])

    def wait(
        self, pred: Callable[[dict[str, Any]], bool], timeout: float, what: str
    ) -> dict[str, Any]:
        """The first line matching ``pred``; :class:`ChildError` after ``timeout`` s or
        when the child exits without printing one."""
        try:
            return self.lines.wait(pred, timeout)
        except TimeoutError:
            pass
        if not self.lines.thread.is_alive():
            # Its stdout ended: the child is exiting, but its exit status may not be
            # there yet; give it a moment so the error says how it ended.
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(5)
        state = (
            f"exited with code {self.proc.returncode}"
            if self.proc.poll() is not None
            else f"no such line within {timeout:g} s"
        )
        tail = self.stderr_tail()
        raise ChildError(
            f"mpm {self.name}: waiting for {what}: {state}"
            + (f"\n--- mpm {self.name} stderr ---\n{tail}" if tail else "")
        )

    def matching(self, pred: Callable[[dict[str, Any]], bool]) -> list[dict[str, Any]]:
        """Every line so far matching ``pred``."""
        return self.lines.matching(pred)

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGTERM, wait up to ``timeout`` s, then SIGKILL; returns the exit code.

        Generous: a monitor finishes its step tests and its recording's footer before it
        exits, and a SIGKILL would truncate the file."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.lines.thread.join(2)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self._stderr.close()
        return self.proc.returncode


def stop_all(children: Sequence[Child | None], timeout: float = 10.0) -> None:
    """Stop ``children`` in reverse start order (each at most once), each given
    ``timeout`` s after SIGTERM (:meth:`Child.stop`)."""
    for child in reversed(children):
        if child is not None:
            child.stop(timeout)
