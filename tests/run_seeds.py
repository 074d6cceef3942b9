"""The seed of a test's random draws: new each run, printed, and settable to reproduce one.

Tests that draw their cases at random call :func:`run_seed`; a failure prints
``MPM_TEST_SEED=<seed>``, and setting that variable replays the same draws.
"""

from __future__ import annotations

import os
import time


def run_seed() -> int:
    """A seed that changes per run (or ``MPM_TEST_SEED``), printed for reproduction."""
    seed = int(os.environ.get("MPM_TEST_SEED", time.time_ns() % 2**31))
    print(f"MPM_TEST_SEED={seed}")
    return seed
