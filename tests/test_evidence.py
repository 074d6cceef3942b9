"""Evidence across windows: disjoint chains, the change-point test, the budget, the gate.

Rates are checked with computed tolerances: a count of exceedances among ``M`` draws
passes when it is at most the ``1 - 1e-3`` quantile of Binomial(M, p) (a false failure
under 1e-3), and ``M`` is chosen so that a doubled rate exceeds that quantile with
probability at least 0.9 (the computation is in the test).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom, chi2

from monitor.analysis import DetectionOutcome, UpdateOutcome
from monitor.evidence import AlarmBudget, Chain, Entry, EvidenceLedger
from monitor.evidence.gate import confirm, unflagged_alarms
from monitor.evidence.sequence import ONSETS, onset_grid
from monitor.types import (
    DetectionResult,
    ElementEstimate,
    ElementVerdict,
    ExcitationResult,
    UpdateResult,
)
from sim.model import ELEMENT_NAMES
from tests.run_seeds import run_seed

WINDOW = 1800  # samples of a 5 h window


def _chain(xs: np.ndarray, ses: np.ndarray) -> Chain:
    chain = Chain()
    for i, (x, se) in enumerate(zip(xs, ses, strict=True)):
        assert chain.offer(Entry(i * WINDOW, (i + 1) * WINDOW, float(x), float(se)))
    return chain


def _tolerance(M: int, p: float) -> int:
    """The largest passing count, and the check that a doubled rate fails with p >= 0.9."""
    limit = int(binom.ppf(1 - 1e-3, M, p))
    assert binom.sf(limit, M, 2 * p) >= 0.9, "too few draws to catch a doubled rate"
    return limit


def test_the_pooled_statistic_has_its_null_size() -> None:
    """With no shift, the growing window's z^2 exceeds the chi-square(1) 1% point 1% of the
    time, whatever the standard errors (inverse-variance pooling)."""
    rng = np.random.default_rng(run_seed())
    M, alpha = 4000, 0.01
    c = chi2.isf(alpha, 1)
    hits = 0
    for _ in range(M):
        n = int(rng.integers(1, 8))
        ses = rng.uniform(0.05, 2.0, n)
        grown = _chain(rng.normal(0.0, ses), ses).since_start()
        assert grown is not None
        hits += grown.z2 >= c
    assert hits <= _tolerance(M, alpha), hits
    assert hits >= int(binom.isf(1 - 1e-3, M, alpha / 2)), hits  # and not far too few


def test_the_max_over_onsets_stays_within_its_bonferroni_bound() -> None:
    """The largest z^2 over the onset grid: at most ONSETS times the per-test level."""
    rng = np.random.default_rng(run_seed())
    M, alpha = 3000, 0.002
    c = chi2.isf(alpha, 1)
    hits = 0
    for _ in range(M):
        ses = rng.uniform(0.05, 2.0, 40)
        best = _chain(rng.normal(0.0, ses), ses).pooled()
        assert best is not None
        hits += best.z2 >= c
    bound = len(onset_grid(40)) * alpha
    assert len(onset_grid(40)) <= ONSETS
    assert hits <= int(binom.ppf(1 - 1e-3, M, bound)), hits


def test_a_shift_that_appears_late_is_not_diluted_by_the_data_before_it() -> None:
    rng = np.random.default_rng(run_seed())
    budget = AlarmBudget()
    ses = np.full(40, 0.05)
    xs = np.concatenate([np.zeros(32), np.full(8, 0.3)]) + rng.normal(0.0, ses)
    chain = _chain(xs, ses)
    change = chain.change(budget.threshold)
    best = chain.pooled()
    assert change is not None and best is not None
    assert 28 * WINDOW <= change.from_seq <= 32 * WINDOW
    # pooled over the 8 shifted windows: se 0.05 / sqrt(8); 5 se is far beyond chance
    assert abs(best.x - 0.3) < 5 * 0.05 / 8**0.5, best
    grown_over_all = float(np.mean(xs))
    assert grown_over_all < 0.1  # what the growing window from the start would say


def test_a_change_back_is_noticed() -> None:
    rng = np.random.default_rng(run_seed())
    budget = AlarmBudget()
    ledger = EvidenceLedger(budget)
    verdicts = []
    for i in range(30):
        x = 0.4 if 5 <= i < 15 else 0.0
        shifts = {"k": {"relative": x + float(rng.normal(0, 0.03)), "se": 0.03}}
        out = ledger.add("mill", 1, 1 / 360, (i * WINDOW, (i + 1) * WINDOW), _result(shifts))
        verdicts.append(out["g21"])
    assert verdicts[4].verdict == "ok"
    assert all(v.verdict == "mismatch" for v in verdicts[6:15])
    assert verdicts[-1].verdict == "ok"
    back = next(v for v in verdicts[15:] if v.verdict != "mismatch")
    assert back.reason.startswith("changed back"), back
    assert len(verdicts[-1].changes_t_h) >= 2


def test_an_overlapping_window_replaces_only_what_it_outweighs() -> None:
    chain = Chain()
    assert chain.offer(Entry(0, 1800, 0.1, 0.2))
    assert not chain.offer(Entry(600, 2400, 0.1, 0.3))  # less information: dropped
    assert chain.offer(Entry(600, 2400, 0.1, 0.1))  # more: replaces
    assert [(e.from_seq, e.se) for e in chain.entries] == [(600, 0.1)]
    assert chain.offer(Entry(2400, 4200, 0.0, 0.5))  # disjoint: added
    assert len(chain.entries) == 2
    assert not chain.offer(Entry(4200, 6000, float("nan"), 0.1))


def test_the_budget_spends_one_false_alarm_per_30_days_over_every_test() -> None:
    b = AlarmBudget(false_per_30_days=1.0, check_interval_h=1 / 6)
    assert b.checks_per_30_days == pytest.approx(4320)
    assert b.alpha * b.tests_per_30_days == pytest.approx(1.0)
    assert chi2.sf(b.threshold, 1) == pytest.approx(b.alpha, rel=1e-6)
    slower = AlarmBudget(check_interval_h=1.0)
    assert slower.threshold < b.threshold
    z = b.threshold**0.5 + 0.8416
    assert b.seeable(0.1 / z * 0.99, 0.1) and not b.seeable(0.1 / z * 1.01, 0.1)


def _result(
    g21_shifts: dict[str, dict[str, float]], flagged: tuple[str, ...] = ()
) -> DetectionResult:
    elements = {}
    for n in ELEMENT_NAMES:
        verdict = "mismatch" if n in flagged else "ok"
        shifts = g21_shifts if n == "g21" else {"k": {"relative": 0.0, "se": 0.01}}
        elements[n] = ElementVerdict(verdict, 0.0, 0.01, 0.1, details={"shifts": shifts})
    return DetectionResult("test", ExcitationResult("test", {}), elements)


def test_the_gate_proposes_only_confirmed_flags() -> None:
    ledger = EvidenceLedger()
    weak = {"k": {"relative": 0.2, "se": 0.1}}  # z^2 4: far below the threshold
    result = _result(weak, flagged=("g21", "g32"))
    evidence = ledger.add("mill", 1, 1 / 360, (0, WINDOW), result)
    est = ElementEstimate(1.0, 1.0, 0.0, {}, {})
    update = UpdateOutcome(
        "u", UpdateResult("u", {"g21": est, "g32": est}, 1.0, 0.5, {}), None, 0.1
    )
    detection, kept = confirm(DetectionOutcome("test", result, None, 0.1), update, evidence)
    assert detection.flagged == [] and kept is None and detection.result is not None
    assert "not confirmed across windows" in detection.result.elements["g21"].details["reason"]
    strong = _result({"k": {"relative": 0.5, "se": 0.01}}, flagged=("g21", "g32"))
    evidence = ledger.add("mill", 1, 1 / 360, (WINDOW, 2 * WINDOW), strong)
    detection, kept = confirm(DetectionOutcome("test", strong, None, 0.1), update, evidence)
    assert detection.flagged == ["g21"]
    assert kept is not None and kept.result is not None and list(kept.result.elements) == ["g21"]
    alone = _result({"k": {"relative": 0.5, "se": 0.01}})
    evidence = ledger.add("mill", 1, 1 / 360, (2 * WINDOW, 3 * WINDOW), alone)
    assert unflagged_alarms(DetectionOutcome("test", alone, None, 0.1), evidence) == ["g21"]
    # a new model version starts a new epoch: no evidence carried over
    evidence = ledger.add("mill", 2, 1 / 360, (3 * WINDOW, 4 * WINDOW), _result(weak))
    assert evidence["g21"].verdict != "mismatch"


def test_an_old_ok_expires_when_no_new_evidence_comes() -> None:
    """No shifts reported (the element's MV failed the excitation check): the last "ok"
    stands for STALE_H, then becomes "inconclusive"."""
    from monitor.evidence.ledger import STALE_H

    T = 1 / 360
    ledger = EvidenceLedger()
    good = {"k": {"relative": 0.0, "se": 0.005}}
    assert ledger.add("mill", 1, T, (0, WINDOW), _result(good))["g21"].verdict == "ok"
    silent = _result({})
    soon = WINDOW + round(STALE_H / T) - 1
    assert ledger.add("mill", 1, T, (soon - WINDOW, soon), silent)["g21"].verdict == "ok"
    late = WINDOW + round(STALE_H / T) + 1
    later = ledger.add("mill", 1, T, (late - WINDOW, late), silent)["g21"]
    assert later.verdict == "inconclusive" and "no evidence since" in later.reason
