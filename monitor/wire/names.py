"""The plant's signal and element names, as they appear in keys and payloads.

Element ``gij`` maps MV ``j`` to CV ``i`` (one-based). The simulator's model and the
monitor's windows use these names too, so both sides of the bus agree on them.
"""

from __future__ import annotations

__all__ = ["CV_NAMES", "ELEMENT_NAMES", "MV_NAMES"]

CV_NAMES: tuple[str, ...] = ("PSE", "LOAD", "SLEV")
MV_NAMES: tuple[str, ...] = ("CFF", "MFS", "SFW")
ELEMENT_NAMES: tuple[str, ...] = tuple(
    f"g{i + 1}{j + 1}" for i in range(len(CV_NAMES)) for j in range(len(MV_NAMES))
)
