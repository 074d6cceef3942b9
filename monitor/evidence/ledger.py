"""A plant's evidence per element while the model in force is unchanged.

The detector reports, per element and window, each parameter's relative shift from
the model in force with its standard error (the ``shifts`` of its verdict details;
a detector without them gives no evidence, and its verdicts pass unchanged). Each
(element, parameter) has a :class:`~monitor.evidence.sequence.Chain`; a new model in
force starts a new epoch (the null is always the model in force). An element's
evidence verdict:

* ``mismatch``: some parameter's shift test reaches the budget's threshold and its
  pooled shift since the onset is material (``|shift| >= material``, relative);
* ``ok``: no parameter does, and every parameter's pooled standard error since the
  last change is small enough that a material shift would have reached the
  threshold with 80% probability;
* ``inconclusive`` otherwise (no evidence yet, or not enough), and in place of ``ok``
  when the element's newest evidence is older than :data:`STALE_H` (its MV has not
  moved enough since: an old "ok" says nothing of a change after it).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from monitor.evidence.budget import AlarmBudget
from monitor.evidence.sequence import Chain, Entry
from monitor.types import DetectionResult

__all__ = ["MATERIAL", "STALE_H", "ElementEvidence", "EvidenceLedger", "PlantEvidence"]

MATERIAL = 0.1
"""A material shift of a parameter, relative to the model's value (10%)."""
STALE_H = 12.0
"""An "ok" needs evidence that ends within this many hours of the newest window."""


@dataclass(frozen=True)
class ElementEvidence:
    """One element's accumulated verdict, the figures behind it, and its change-points."""

    element: str
    verdict: str
    reason: str
    onset_t_h: float | None
    parameters: Mapping[str, Mapping[str, float]]
    changes_t_h: tuple[float, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        return {
            "verdict": self.verdict,
            "reason": self.reason,
            "onset_t_h": self.onset_t_h,
            "parameters": {p: dict(v) for p, v in self.parameters.items()},
            "changes_t_h": list(self.changes_t_h),
        }


@dataclass
class PlantEvidence:
    """Chains of one plant under one model version."""

    version: int
    budget: AlarmBudget
    sample_time_h: float
    chains: dict[tuple[str, str], Chain] = field(default_factory=dict)
    last: dict[str, ElementEvidence] = field(default_factory=dict)

    def add(
        self, from_seq: int, to_seq: int, result: DetectionResult
    ) -> dict[str, ElementEvidence]:
        """Offer one analysed window's estimates; every element's evidence after it."""
        for name, v in result.elements.items():
            shifts = v.details.get("shifts") if v.verdict != "insufficient_excitation" else None
            for p, s in (shifts or {}).items():
                x, se = s.get("relative"), s.get("se")
                if x is None or se is None:
                    continue
                chain = self.chains.setdefault((name, p), Chain())
                chain.offer(Entry(from_seq, to_seq, float(x), float(se)))
        out = {name: self._judge(name, to_seq) for name in result.names}
        self.last = out
        return out

    def _judge(self, name: str, now_seq: int) -> ElementEvidence:
        c = self.budget.threshold
        T = self.sample_time_h
        params: dict[str, dict[str, float]] = {}
        alarms: list[tuple[float, str, float]] = []  # (z2, parameter, onset t_h)
        seeable = True
        changes: list[float] = []
        newest = -1
        for (el, p), chain in sorted(self.chains.items()):
            if el != name:
                continue
            chain.change(c)
            newest = max([newest] + [e.to_seq for e in chain.entries])
            changes += [ch.from_seq * T for ch in chain.changes]
            best, grown = chain.pooled(), chain.since_start()
            if best is None or grown is None:
                continue
            params[p] = {
                "shift": best.x,
                "se": best.se,
                "z2": best.z2,
                "onset_t_h": best.from_seq * T,
                "windows": best.entries,
                "shift_since_change": grown.x,
                "se_since_change": grown.se,
            }
            if best.z2 >= c and abs(best.x) >= MATERIAL:
                alarms.append((best.z2, p, best.from_seq * T))
            seeable = seeable and self.budget.seeable(grown.se, MATERIAL)
        before = self.last.get(name)
        if alarms:
            z2, p, onset = max(alarms)
            verdict, onset_t_h = "mismatch", onset
            reason = f"{p} shift since {onset:.2f} h, z^2 {z2:.3g} >= {c:.3g}"
        elif params and seeable and (now_seq - newest) * T > STALE_H:
            verdict, onset_t_h = "inconclusive", None
            reason = f"no evidence since {newest * T:.2f} h (its MV has not moved enough)"
        elif params and seeable:
            verdict, onset_t_h, reason = "ok", None, "a material shift would have been seen"
        else:
            verdict, onset_t_h = "inconclusive", None
            reason = "no evidence yet" if not params else "not enough information yet"
        if before is not None and before.verdict == "mismatch" and verdict != "mismatch":
            reason = f"changed back ({reason})"
        return ElementEvidence(
            name, verdict, reason, onset_t_h, params, tuple(sorted(set(changes)))
        )


@dataclass
class EvidenceLedger:
    """Every plant's evidence; a plant's new model version starts its new epoch."""

    budget: AlarmBudget = field(default_factory=AlarmBudget)
    plants: dict[str, PlantEvidence] = field(default_factory=dict)

    def add(
        self,
        plant: str,
        version: int,
        sample_time_h: float,
        span: tuple[int, int],
        result: DetectionResult,
    ) -> dict[str, ElementEvidence]:
        book = self.plants.get(plant)
        if book is None or book.version != version:
            book = self.plants[plant] = PlantEvidence(version, self.budget, sample_time_h)
        return book.add(span[0], span[1], result)
