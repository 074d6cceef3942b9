"""``mpm compare --random``: a small randomized benchmark with a seed that changes per run.

The seed is printed (``MPM_TEST_SEED=<seed> pytest ...`` reproduces a failure). Twelve
draws over two worker processes: every draw is a valid scenario file that reruns with
``mpm study`` to the same verdicts; the rates are consistent with the records and
their confidence intervals hold them; the default detector's miss and alarm counts
stay within what its development rates exceed with probability below 1e-3, and it is
ahead of the baseline.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from scipy.stats import binom

from monitor.cli.compare import add_compare_command
from monitor.compare_random import RandomRecord, run_random, to_markdown
from monitor.config import Config
from monitor.random_draws import DISTRIBUTION
from monitor.study import run_study
from sim.scenario import load_scenario
from tests.run_seeds import run_seed

DRAWS = 12
FALSE_FAILURE = 1e-3
DEV_RATES = {  # sensitivity's miss (1 - exact) and alarm rates, development seed 2026
    # one-sided 95% upper bounds of the counts (misses 0/25 and 0/23, wrong element
    # 1/200, false alarm 1/63), so a false failure stays under 1e-3 wherever the true
    # rate is under them
    "exact_material": 0.113,
    "exact_localisable": 0.122,
    "wrong_element": 0.0235,
    "false_alarm_nominal": 0.0731,
}
DETECTORS = ("sensitivity", "partial_correlation", "cross_correlation")


@pytest.fixture(scope="module")
def benchmark(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[RandomRecord], dict, dict]:
    seed = run_seed()
    out = tmp_path_factory.mktemp("random")
    return run_random(DRAWS, seed, DETECTORS, out, workers=2)


def test_every_draw_is_a_scenario_file_with_a_record(benchmark) -> None:
    records, _, meta = benchmark
    assert len(records) == meta["draws"] == DRAWS
    assert [r.index for r in records] == list(range(DRAWS))
    for r in records:
        scenario = load_scenario(r.file)
        assert tuple(scenario.mismatched_elements) == r.truth
        assert set(r.flagged) == set(DETECTORS) and not r.errors
        assert set(r.material) == set(r.truth) == set(r.excited) == set(r.localisable)
        assert all(lam >= 0 for lam in r.localisable.values())
    assert meta["nominal"] + meta["mismatch"] == DRAWS


def test_a_draw_reruns_with_mpm_study_to_the_same_verdicts(config: Config, benchmark) -> None:
    records, _, _ = benchmark
    record = max(records, key=lambda r: (bool(r.flagged["sensitivity"]), len(r.truth)))
    study = run_study(load_scenario(record.file), config)
    flagged = tuple(study.report["runs"]["mismatch"]["detection"]["flagged"])
    assert flagged == record.flagged["sensitivity"]


def test_rates_agree_with_the_records(benchmark) -> None:
    records, summary, meta = benchmark
    for d in DETECTORS:
        s = summary[d]
        assert s["exact_all"] == [sum(r.exact(d) for r in records), DRAWS]
        assert s["false_alarm_nominal"][1] == meta["nominal"]
        assert s["exact_material"][1] == meta["target"] >= s["exact_material_excited"][1]
        assert s["exact_localisable"][1] == meta["localisable"] <= meta["target"]
        assert s["exact_localisable"][0] <= s["exact_material"][0]
        bins = s["by_lambda"]
        assert sum(b["draws"] for b in bins) == meta["target"]
        assert sum(b["exact"] for b in bins) == s["exact_material"][0]
        for key, (lo, hi) in s["ci"].items():
            k, n = s[key]
            assert lo <= k / max(n, 1) <= hi, key
        tp, pos = s["recall"]
        assert pos == sum(len(r.truth) for r in records) and 0 <= tp <= pos
        assert len(s["misses"]) == meta["target"] - s["exact_material"][0]
        assert sum(s["miss_causes"].values()) == len(s["misses"])
        for m in s["misses"]:
            extra = set(m["flagged"]) - set(m["truth"])
            assert (m["cause"] == "extra") == bool(extra)
            if m["cause"] == "ok":
                assert "ok" in m["verdicts"].values()
        per = s["per_element"].values()
        assert sum(p["recall"][0] for p in per) == tp and sum(p["recall"][1] for p in per) == pos
        assert [sum(p["false_positive"][i] for p in per) for i in (0, 1)] == list(
            s["false_positive_elements"]
        )
    text = to_markdown(summary, meta)
    assert text.index(DISTRIBUTION) < text.index("| measure |")  # the distribution first
    assert str(meta["random_seed"]) in text


def limit_and_power(n: int, p0: float) -> tuple[int, float]:
    """The largest count a rate ``p0`` exceeds with probability below 1e-3 in ``n`` draws
    (the false-failure bound), and the probability a doubled rate exceeds it."""
    limit = int(binom.isf(FALSE_FAILURE, n, p0))
    assert binom.sf(limit, n, p0) < FALSE_FAILURE
    return limit, float(binom.sf(limit, n, min(2 * p0, 1.0)))


@pytest.mark.parametrize("key", sorted(DEV_RATES))
def test_the_default_detector_holds_its_development_rates(benchmark, key: str) -> None:
    """Each miss or alarm count of ``sensitivity`` within what its development rate
    exceeds with probability below 1e-3. Twelve draws hold a doubling with the power
    printed (low for the rare events); ``.ci/check-benchmark`` holds the material miss
    rate to a doubling with power >= 0.9 on 200 draws."""
    _, summary, _ = benchmark
    k, n = summary["sensitivity"][key]
    count = n - k if key.startswith("exact") else k
    limit, power = limit_and_power(n, DEV_RATES[key])
    print(f"{key}: {count}/{n}, limit {limit}, power against a doubling {power:.2f}")
    assert count <= limit, (key, count, n, limit)


def test_the_default_detector_is_ahead_of_the_baseline(benchmark) -> None:
    records, summary, _ = benchmark
    sens, base = summary["sensitivity"], summary["cross_correlation"]
    # Recall, paired per mismatched element: only the baseline's finds against only
    # sensitivity's, by a one-sided sign test at 1e-3.
    hits = [(e in r.flagged["sensitivity"], e in r.flagged["cross_correlation"])
            for r in records for e in r.truth]  # fmt: skip
    only_base = sum(b and not a for a, b in hits)
    only_sens = sum(a and not b for a, b in hits)
    assert binom.sf(only_base - 1, only_base + only_sens, 0.5) >= FALSE_FAILURE, hits
    # Exact on the material draws: the baseline finds none at its development rate.
    assert sens["exact_material"][0] >= base["exact_material"][0]


def test_the_command_takes_random_options(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser(prog="mpm")
    add_compare_command(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(
        ["compare", "--random", "5", "--random-seed", "9", "--out-dir", str(tmp_path), "--json"]
    )
    assert (args.random, args.random_seed, args.out_dir, args.json) == (5, 9, str(tmp_path), True)
