"""Which of a window's flagged elements the evidence across windows confirms.

The daemon files a proposal for a window's flagged elements; with evidence, only the
flagged elements whose accumulated verdict is ``mismatch`` are proposed (the others
become "inconclusive", saying why), so a proposal needs both the window's localisation
and the false-alarm budget's threshold. Elements the evidence calls ``mismatch`` but
the window did not flag are reported (:func:`unflagged_alarms`), not proposed: the
window's updater did not re-identify them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

from monitor.analysis import DetectionOutcome, UpdateOutcome
from monitor.evidence.ledger import ElementEvidence
from monitor.types import ElementVerdict

__all__ = ["confirm", "unflagged_alarms"]


def confirm(
    detection: DetectionOutcome,
    update: UpdateOutcome | None,
    evidence: Mapping[str, ElementEvidence],
) -> tuple[DetectionOutcome, UpdateOutcome | None]:
    """The detection with unconfirmed flags made inconclusive, and the update cut to match."""
    result = detection.result
    if result is None or not detection.flagged:
        return detection, update
    unconfirmed = [
        n for n in detection.flagged if n not in evidence or evidence[n].verdict != "mismatch"
    ]
    if not unconfirmed:
        return detection, update
    elements = dict(result.elements)
    for n in unconfirmed:
        v = elements[n]
        why = evidence[n].reason if n in evidence else "no evidence"
        details = {
            **v.details,
            "reason": f"flagged in this window, not confirmed across windows: {why}",
        }
        elements[n] = ElementVerdict(
            "inconclusive", v.score, v.bound, v.threshold, v.lag_at_max, v.curve, details
        )
    detection = replace(detection, result=replace(result, elements=elements))
    if update is not None and update.result is not None:
        kept = {n: e for n, e in update.result.elements.items() if n in detection.flagged}
        update = replace(update, result=replace(update.result, elements=kept)) if kept else None
    return detection, update


def unflagged_alarms(
    detection: DetectionOutcome, evidence: Mapping[str, ElementEvidence]
) -> list[str]:
    """Elements the evidence calls ``mismatch`` that the window did not flag."""
    return sorted(
        n for n, e in evidence.items() if e.verdict == "mismatch" and n not in detection.flagged
    )
