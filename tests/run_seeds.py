"""The seed of a test's random draws: new each session, printed, and settable to replay.

Tests that draw their cases at random call :func:`run_seed`. One seed serves the whole
pytest session: it is in the report header, and ``tests/conftest.py`` adds it to the
report of every failing test, so ``MPM_TEST_SEED=<seed> pytest ...`` replays the
failure even when the draws came from a module-scoped fixture set up by another test.
The seed is put into the environment when first drawn, so pytest-xdist's workers
(started by the session that imported this module first) draw the same cases.
"""

from __future__ import annotations

import os
import time

SESSION_SEED = int(os.environ.setdefault("MPM_TEST_SEED", str(time.time_ns() % 2**31)))


def run_seed() -> int:
    """The session's seed (or ``MPM_TEST_SEED``), printed for reproduction."""
    print(f"MPM_TEST_SEED={SESSION_SEED}")
    return SESSION_SEED
