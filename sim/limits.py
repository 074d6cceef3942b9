"""Bounds on what a scenario or configuration may ask of the simulation.

Each bound is physical (a set-point inside the CV's limits, a noise smaller than
the CV's range) or computational (a run the closed loop finishes in well under a
minute, a QP that fits in memory); values beyond them are errors naming the key,
never a multi-GiB allocation or a silent hour of computing. Times in hours, counts
in samples of ``SAMPLE_TIME_H``.
"""

from __future__ import annotations

__all__ = [
    "FACTOR_MAX",
    "FACTOR_MIN",
    "MAX_CONSTRAINED_STEPS",
    "MAX_DURATION_H",
    "MAX_FREE_MOVES",
    "MAX_NOISE_SCALE",
    "MAX_PREDICTION_HORIZON",
    "MAX_SEED",
    "MIN_DURATION_H",
    "SAMPLE_TIME_H",
]

SAMPLE_TIME_H = 10.0 / 3600.0
"""The plant's and controller's sample time, 10 s."""

MAX_DURATION_H = 48.0
"""Longest detection run: 17,280 samples (a study of it takes about half a minute)."""

MIN_DURATION_H = 0.1
"""Shortest detection run: 36 samples, the least a detector's window can work with."""

MAX_PREDICTION_HORIZON = 2000
"""Longest prediction horizon, samples (5.6 h; the default is 800)."""

MAX_FREE_MOVES = 100
"""Most free moves per MV (control horizon / block; the default is 20)."""

MAX_CONSTRAINED_STEPS = 400
"""Most prediction steps carrying CV bounds (the default is 48)."""

FACTOR_MIN = 1e-3
FACTOR_MAX = 1e3
"""Range of a mismatch's gain, pole and time-constant factors: beyond three orders of
magnitude it is another plant, not a mismatch of this one."""

MAX_NOISE_SCALE = 100.0
"""Largest ``--noise-scale``."""

MAX_SEED = 2**63 - 1
"""Largest seed (TOML's largest integer)."""
