"""The false-alarm rule: at most ``false_per_30_days`` false alarms per plant, expected.

Every check of the evidence is a family of tests: per element, per parameter, per
candidate onset, and two kinds (a shift from the model since the onset; a change of
the shift at the onset). Over 30 days a plant is checked at most
``30 * 24 / check_interval_h`` times (the scheduler's cadence; analyses are fewer).
Each test gets ``alpha = false_per_30_days / (checks * elements * parameters * onsets
* kinds)``: by Boole's inequality the expected number of tests that exceed their
threshold under no mismatch is at most ``false_per_30_days`` per 30 days, whatever the
dependence between tests (successive checks share most of their windows, so the
tests are strongly positively correlated and the true rate is far lower). A false
proposal needs such an exceedance, so the same bound holds for proposals.
"""

from __future__ import annotations

from dataclasses import dataclass

from scipy.stats import chi2, norm

__all__ = ["AlarmBudget"]


@dataclass(frozen=True)
class AlarmBudget:
    """How many tests a plant runs in 30 days and the threshold that holds the rate.

    Parameters
    ----------
    false_per_30_days : expected false alarms allowed per plant and 30 days.
    check_interval_h : the scheduler's check cadence, h (each check may test).
    elements : elements of the model (9 on the mill).
    parameters : parameters per element (gain, pole, delay).
    onsets : candidate onsets per test (:data:`monitor.evidence.sequence.ONSETS`).
    kinds : tests per onset (a shift since the onset, a change at it).
    """

    false_per_30_days: float = 1.0
    check_interval_h: float = 1.0 / 6.0
    elements: int = 9
    parameters: int = 3
    onsets: int = 10
    kinds: int = 2

    @property
    def checks_per_30_days(self) -> float:
        return 30.0 * 24.0 / self.check_interval_h

    @property
    def tests_per_30_days(self) -> float:
        return self.checks_per_30_days * self.elements * self.parameters * self.onsets * self.kinds

    @property
    def alpha(self) -> float:
        """The level of each test (two-sided)."""
        return self.false_per_30_days / self.tests_per_30_days

    @property
    def threshold(self) -> float:
        """The squared z (chi-square, 1 dof) a test must reach."""
        return float(chi2.isf(self.alpha, 1))

    def seeable(self, se: float, material: float, power: float = 0.8) -> bool:
        """Whether a shift of size ``material`` would reach the threshold with ``power``
        given a pooled standard error ``se`` (same units)."""
        z = self.threshold**0.5 + float(norm.ppf(power))
        return se > 0 and material / se >= z
