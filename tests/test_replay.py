"""``mpm replay``: the daemon's logic over a scenario in plant time, through the real CLI.

A gain change of g21 by +50% appearing at 2 h on a 16 h day with five set-point moves
is found with near certainty on one window (its z^2 is in the thousands against a
threshold of about 26), so the run must propose g21 and nothing else, after the onset;
approved, the controller's model changes and the evidence starts again on it.
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binom

from monitor.compare_routine import RoutineRecord, poisson_upper, summarise_routine
from monitor.random_draws import scenario_toml
from monitor.routine_draws import draw_routine_day
from monitor.tomlcheck import read_toml
from sim.scenario import parse_scenario
from tests.run_seeds import run_seed

DAY = """name = "g21-appears"
duration_h = 16.0
seed = {seed}
[noise]
PSE = 0.0005
LOAD = 0.0005
SLEV = 0.05
[[setpoint]]
at_h = 1.0
LOAD = 0.47
[[setpoint]]
at_h = 4.0
SLEV = 33.0
[[setpoint]]
at_h = 7.0
LOAD = 0.44
[[setpoint]]
at_h = 11.0
SLEV = 31.0
[[setpoint]]
at_h = 14.0
PSE = 0.82
[[mismatch]]
element = "g21"
gain = 1.5
at_h = 2.0
"""

THERE_AND_BACK = """name = "g21-there-and-back"
duration_h = 30.0
seed = {seed}
[noise]
PSE = 0.0005
LOAD = 0.0005
SLEV = 0.05
[[setpoint]]
at_h = 1.0
LOAD = 0.47
[[setpoint]]
at_h = 5.0
SLEV = 33.0
[[setpoint]]
at_h = 9.0
LOAD = 0.44
[[setpoint]]
at_h = 13.0
SLEV = 31.0
[[setpoint]]
at_h = 17.0
LOAD = 0.49
[[setpoint]]
at_h = 21.0
LOAD = 0.44
[[setpoint]]
at_h = 25.0
LOAD = 0.48
[[mismatch]]
element = "g21"
gain = 1.5
at_h = 6.0
[[mismatch]]
element = "g21"
gain = 1.0
at_h = 15.0
"""


def _replay(path: Path, *flags: str) -> dict:
    run = subprocess.run(
        [sys.executable, "-m", "monitor.cli", "replay", str(path), "--json", *flags],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout)


def test_replay_proposes_the_mismatch_that_appears_and_applies_it(tmp_path: Path) -> None:
    path = tmp_path / "day.toml"
    path.write_text(DAY.format(seed=run_seed() % 2**31))
    out = _replay(path)
    assert out["proposed"] == ["g21"]
    # plans (windows that left elements unsettled): each names its elements and its fate
    for plan in out["plans"]:
        assert plan["elements"] and plan["outcome"], plan
    assert all(p["t_h"] > 2.0 for p in out["proposals"])
    assert out["proposals"][0]["outcome"].startswith("applied")
    assert [v["version"] for v in out["versions"]][:2] == [1, 2]
    times = [e["t_h"] for e in out["timeline"]]
    assert times == sorted(times) and len(times) == out["analyses"] > 0
    after = [e for e in out["timeline"] if e["model_version"] == 2]
    assert after and all("g21" not in e["flagged"] for e in after)
    # evidence on the first model before the onset never calls g21 a mismatch
    before = [e for e in out["timeline"] if e["t_h"] <= 2.0]
    assert all(e["evidence"]["g21"] != "mismatch" for e in before)


def test_replay_without_approval_keeps_the_model(tmp_path: Path) -> None:
    path = tmp_path / "day.toml"
    path.write_text(DAY.format(seed=run_seed() % 2**31 + 1))
    out = _replay(path, "--approve", "none", "--no-plans")
    assert out["proposed"] == ["g21"]
    assert out["plans"] == []
    assert [v["version"] for v in out["versions"]] == [1]
    assert all(p["outcome"] == "pending" for p in out["proposals"])


def test_a_change_back_is_noticed(tmp_path: Path) -> None:
    """g21 +50% from 6 h, back to the model at 15 h, nothing approved: the evidence calls
    g21 a mismatch after 6 h and stops doing so after 15 h, on one pending proposal."""
    path = tmp_path / "back.toml"
    path.write_text(THERE_AND_BACK.format(seed=run_seed() % 2**31))
    out = _replay(path, "--approve", "none")
    g21 = [(e["t_h"], e["evidence"]["g21"]) for e in out["timeline"] if "evidence" in e]
    found = [t for t, v in g21 if v == "mismatch"]
    assert found and 6.0 < found[0] < 15.0 and all(t > 6.0 for t in found)
    assert g21[-1][1] != "mismatch", g21
    assert out["proposed"] == ["g21"] and len(out["proposals"]) == 1
    assert out["proposals"][0]["refreshed"] >= 1  # refreshed, not filed again


def test_a_bad_scenario_is_one_line_exit_2(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(DAY.format(seed=1).replace("at_h = 2.0", "at_h = 20.0"))
    run = subprocess.run(
        [sys.executable, "-m", "monitor.cli", "replay", str(path)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and "mismatch[0].at_h" in lines[0]


def test_routine_days_follow_their_stated_distribution() -> None:
    rng = np.random.default_rng(run_seed())
    nominal = 0
    for i in range(300):
        data = draw_routine_day(rng, i)
        sc = parse_scenario(read_toml("day", text=scenario_toml(data)), "day")
        assert 24.0 <= sc.duration_h <= 48.0
        times = [s.at_h for s in sc.setpoints]
        assert 1.0 <= times[0] <= 4.0
        assert all(2.0 - 1e-3 <= b - a <= 8.0 + 1e-3 for a, b in itertools.pairwise(times))
        assert all(1 <= len(s.values) <= 2 for s in sc.setpoints)
        assert all(0.0 <= m.at_h <= 0.6 * sc.duration_h for m in sc.mismatches)
        assert len(sc.mismatches) <= 2
        nominal += not sc.mismatches
    # a third nominal: Binomial(300, 1/3) within its two-sided 1e-3 quantiles
    assert binom.ppf(5e-4, 300, 1 / 3) <= nominal <= binom.isf(5e-4, 300, 1 / 3), nominal


def test_the_routine_scores_count_what_they_say() -> None:
    def rec(
        i: int, truth: tuple[str, ...], proposals: list, material: float = 1.0
    ) -> RoutineRecord:
        onsets = {e: 3.0 for e in truth}
        return RoutineRecord(
            i, "", "d", 24.0, truth, onsets, {e: material for e in truth}, proposals
        )

    records = [
        rec(0, ("g21",), [(5.0, ("g21",))]),
        rec(1, ("g21",), [(5.0, ("g21", "g23"))]),
        rec(2, ("g32",), []),
        rec(3, (), [(10.0, ("g11",))]),
        rec(4, (), []),
    ]
    s = summarise_routine(records, ["d"])["d"]
    assert s["exact_material"] == [1, 3] and s["wrong_element"] == [1, 3]
    assert s["median_time_to_exact_h"] == 2.0
    assert s["nominal_false_proposals"] == 1 and s["nominal_plant_days"] == 2.0
    assert poisson_upper(0, 1.0) == pytest.approx(-np.log(0.05))  # no event: ln 20
