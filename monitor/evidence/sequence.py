"""One parameter's estimates across disjoint windows, and a change-point test on them.

Windows the daemon analyses overlap (5 h windows checked every few minutes), so their
estimates are not independent and adding them would count each sample many times.
A :class:`Chain` keeps only windows that do not overlap: a new window replaces the
windows it overlaps when it carries more information (the sum of ``1/se^2``) than
they do together, and is dropped otherwise. The choice depends on the standard errors
only (set by the inputs and the noise), not on the estimates, so it does not bias the
test. Estimates of disjoint windows are close to independent: the noise model is
refitted per window, and the state carried between windows is the model's.

The test is a window-limited GLR for a shift in the mean (Lai, 1998) on inverse-
variance pooled estimates: for a candidate onset ``k`` the pooled estimate since
``k``, ``m_k = sum w_i x_i / W_k`` with ``W_k = sum w_i`` (``w = 1/se^2``), gives
``z_k^2 = m_k^2 W_k`` ("a shift since k"), and ``(m_k - m_<k)^2 / (1/W_k + 1/W_<k)``
("a change at k", which also catches a change back). Onsets are a geometric grid back
from the newest entry (the statistic is flat near its maximum, so little is lost).
After a change is found, the entries before it are dropped: the evidence is a growing
window bounded by the last change.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["MAX_ENTRIES", "ONSETS", "Chain", "Change", "Entry", "onset_grid"]

MAX_ENTRIES = 256
"""Disjoint windows kept (256 5 h windows: 53 days); older ones are dropped."""
ONSETS = 10
"""Candidate onsets per test: entries 1, 2, 4, ..., 256 back, and the first kept."""


@dataclass(frozen=True)
class Entry:
    """One window's estimate ``x`` with standard error ``se`` over ``[from_seq, to_seq)``."""

    from_seq: int
    to_seq: int
    x: float
    se: float

    @property
    def w(self) -> float:
        return 1.0 / self.se**2


@dataclass(frozen=True)
class Change:
    """A change found at entry ``from_seq`` (the onset), with the statistic that found it."""

    from_seq: int
    z2: float
    before: float
    after: float


@dataclass(frozen=True)
class Pooled:
    """The strongest shift since an onset: statistic, onset, estimate and its se."""

    z2: float
    from_seq: int
    x: float
    se: float
    entries: int


def onset_grid(n: int) -> list[int]:
    """Indices of the candidate onsets in a chain of ``n`` entries (at most :data:`ONSETS`)."""
    ks = {0} | {n - 2**i for i in range(ONSETS - 1) if n - 2**i >= 0}
    return sorted(ks)


@dataclass
class Chain:
    """Disjoint windows' estimates of one parameter, newest last."""

    entries: list[Entry] = field(default_factory=list)
    changes: list[Change] = field(default_factory=list)

    def offer(self, entry: Entry) -> bool:
        """Add ``entry`` if it overlaps no kept window or outweighs those it overlaps."""
        if not (np.isfinite(entry.x) and np.isfinite(entry.se) and entry.se > 0):
            return False
        overlapped = [e for e in self.entries if e.to_seq > entry.from_seq]
        if sum(e.w for e in overlapped) >= entry.w:
            return False
        self.entries = [e for e in self.entries if e.to_seq <= entry.from_seq] + [entry]
        self.entries = self.entries[-MAX_ENTRIES:]
        return True

    def _sums(self) -> tuple[np.ndarray, np.ndarray]:
        w = np.array([e.w for e in self.entries])
        wx = np.array([e.w * e.x for e in self.entries])
        # suffix sums: S[k] = sum over entries k.. (k = 0..n)
        W = np.concatenate([np.cumsum(w[::-1])[::-1], [0.0]])
        S = np.concatenate([np.cumsum(wx[::-1])[::-1], [0.0]])
        return W, S

    def change(self, threshold: float) -> Change | None:
        """The strongest change in the mean at a grid onset if it reaches ``threshold``;
        the entries before it are then dropped."""
        n = len(self.entries)
        if n < 2:
            return None
        W, S = self._sums()
        best: Change | None = None
        for k in onset_grid(n):
            if k == 0:
                continue
            w_after, w_before = W[k], W[0] - W[k]
            after, before = S[k] / w_after, (S[0] - S[k]) / w_before
            z2 = (after - before) ** 2 / (1 / w_after + 1 / w_before)
            if best is None or z2 > best.z2:
                best = Change(self.entries[k].from_seq, float(z2), float(before), float(after))
        if best is None or best.z2 < threshold:
            return None
        self.entries = [e for e in self.entries if e.from_seq >= best.from_seq]
        self.changes.append(best)
        return best

    def pooled(self) -> Pooled | None:
        """The largest shift statistic over the grid onsets (None without entries)."""
        n = len(self.entries)
        if n == 0:
            return None
        W, S = self._sums()
        best: Pooled | None = None
        for k in onset_grid(n):
            z2 = S[k] ** 2 / W[k]
            if best is None or z2 > best.z2:
                x = S[k] / W[k]
                best = Pooled(float(z2), self.entries[k].from_seq, float(x), W[k] ** -0.5, n - k)
        return best

    def since_start(self) -> Pooled | None:
        """The pooled estimate over every kept entry (the growing window)."""
        if not self.entries:
            return None
        W, S = self._sums()
        n = len(self.entries)
        return Pooled(
            float(S[0] ** 2 / W[0]), self.entries[0].from_seq, S[0] / W[0], W[0] ** -0.5, n
        )
