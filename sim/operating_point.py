"""Operating point and limits of the milling circuit (the paper's nomenclature table).

Values are in model units: PSE and LOAD as fractions, SLEV in m3, CFF and SFW in
m3/h, MFS in t/h. MFB is held at 2 t/h and MIW follows MFS at 33.33/100; neither is
in the controller's model, so they are reported, not simulated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["MFB_T_PER_H", "MIW_PER_MFS", "PAPER_OPERATING_POINT", "OperatingPoint"]

MFB_T_PER_H = 2.0
"""Steel-ball feed, held constant (t/h)."""
MIW_PER_MFS = 33.33 / 100.0
"""Mill inlet water per unit of solids feed (m3/h per t/h)."""


@dataclass(frozen=True)
class OperatingPoint:
    """Nominal values and hard (MV) / soft (CV) limits, in the model's variable order."""

    u0: NDArray[np.float64]
    u_min: NDArray[np.float64]
    u_max: NDArray[np.float64]
    y0: NDArray[np.float64]
    y_min: NDArray[np.float64]
    y_max: NDArray[np.float64]


def _a(*values: float) -> NDArray[np.float64]:
    return np.array(values, dtype=float)


PAPER_OPERATING_POINT = OperatingPoint(
    u0=_a(442.0, 100.0, 267.0),
    u_min=_a(400.0, 0.0, 0.0),
    u_max=_a(500.0, 200.0, 400.0),
    y0=_a(0.80, 0.45, 30.0),
    y_min=_a(0.60, 0.30, 2.0),
    y_max=_a(0.90, 0.50, 37.5),
)
