"""Progress of long commands on stderr: a bar on a terminal, plain lines otherwise.

Commands that take more than a second or two (``mpm study``, ``mpm bench``, ``mpm
compare``) report each finished stage. On a terminal the stages drive a ``tqdm`` bar;
when stderr is a file or a pipe (CI logs, ``2> log``), or a terminal of unknown width,
each stage is one plain line, so logs stay readable. Library code takes a
``progress`` callback and never prints.
"""

from __future__ import annotations

import shutil
import sys
import time
from types import TracebackType
from typing import IO, Any

__all__ = ["Progress"]


class Progress:
    """``total`` stages of ``label``; call the object with a stage's description when done.

    ``enabled=False`` makes it silent (``--quiet``-style use, or JSON-only callers).
    """

    def __init__(
        self, label: str, total: int, *, stream: IO[str] | None = None, enabled: bool = True
    ) -> None:
        self.label = label
        self.total = total
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.done = 0
        self.t0 = time.perf_counter()
        self._bar: Any = None
        if enabled and _is_tty(self.stream) and shutil.get_terminal_size((0, 0)).columns > 20:
            from tqdm import tqdm

            self._bar = tqdm(
                total=total,
                desc=label,
                file=self.stream,
                leave=False,
                dynamic_ncols=True,
                mininterval=0,  # a handful of stages: show each one
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n}/{total} [{elapsed}] {postfix}",
            )

    def __call__(self, stage: str) -> None:
        self.done += 1
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.set_postfix_str(stage, refresh=False)
            self._bar.update(1)
        else:
            elapsed = time.perf_counter() - self.t0
            self.stream.write(
                f"{self.label}: [{self.done}/{self.total}] {stage} ({elapsed:.1f} s)\n"
            )
            self.stream.flush()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _is_tty(stream: IO[str]) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False
