"""Cap BLAS and OpenMP threads for the project's small dense problems.

The QPs, regressions and filters here are small (tens to hundreds of rows); a
multi-threaded BLAS spends more time waking and synchronising threads than
computing, and on a shared machine each thread competes with the other work:
detection took 10 times longer with the default thread count. Every entry point
(the ``mpm`` command line, the daemon) calls :func:`limit_threads` once at start.

The cap is one thread unless ``MPM_BLAS_THREADS`` says otherwise: an integer is the
cap, ``0`` or ``none`` lifts it (the libraries' own defaults). When
``MPM_BLAS_THREADS`` is unset and the user has set ``OPENBLAS_NUM_THREADS``,
``OMP_NUM_THREADS`` or ``MKL_NUM_THREADS`` themselves, those are respected.
"""

from __future__ import annotations

import os
from typing import Any

__all__ = ["ENV_VAR", "limit_threads", "thread_setting"]

ENV_VAR = "MPM_BLAS_THREADS"
_LIBRARY_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_limiter: Any = None  # keeps the threadpoolctl limiter alive for the process


def thread_setting(environ: dict[str, str] | None = None) -> int | None:
    """The cap to apply (``None``: leave the libraries alone), from the environment.

    Raises ``ValueError`` naming ``MPM_BLAS_THREADS`` when it is not a count.
    """
    env = os.environ if environ is None else environ
    raw = env.get(ENV_VAR)
    if raw is None:
        return None if any(v in env for v in _LIBRARY_VARS) else 1
    text = raw.strip().lower()
    if text in ("0", "none", ""):
        return None
    try:
        count = int(text)
    except ValueError:
        count = -1
    if count < 0:
        raise ValueError(f"{ENV_VAR}: expected a thread count >= 0 or 'none', got {raw!r}")
    return count


def limit_threads(count: int | None = None) -> int | None:
    """Cap BLAS/OpenMP threads at ``count`` (default: :func:`thread_setting`).

    Libraries loaded later read the ``*_NUM_THREADS`` variables set here; those
    already loaded (numpy's and scipy's OpenBLAS) are capped through threadpoolctl.
    Returns the cap applied, or ``None`` when the cap is lifted.
    """
    global _limiter
    if count is None:
        count = thread_setting()
    if count is None:
        return None
    for var in _LIBRARY_VARS:
        os.environ[var] = str(count)
    from threadpoolctl import threadpool_limits

    _limiter = threadpool_limits(limits=count)
    return count
