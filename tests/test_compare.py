"""``mpm compare`` on real closed-loop runs: structure, scoring, the table, the guards.

One small comparison (two scenarios, seed 101, two built-in detectors plus a plugin
whose detector raises and one whose factory raises) is shared by the tests.
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Callable
from typing import Any

import pytest

from monitor import hookimpl
from monitor.cli.compare import add_compare_command, parse_seeds
from monitor.compare import COMPARED_RUNS, ComparisonResult, compare_detectors
from monitor.config import Config
from monitor.detector_variants import parse_variant
from monitor.errors import ConfigError, MpmError, PluginError
from monitor.plugin_manager import PluginHost, get_plugin_manager
from monitor.study import RUN_NAMES, run_study
from monitor.types import DetectionResult, DetectorSpec, ExcitationResult
from monitor.window import Window
from sim.scenario import load_scenario

SCENARIOS = ("gain-g21", "nominal")
VARIANT = "sensitivity:threshold=1e9"  # the same plugin, nothing material
DETECTORS = ("sensitivity", "cross_correlation", "exploding", "unbuildable", VARIANT)


class _Exploding:
    name = "exploding"

    def detect(self, window: Window, excitation: ExcitationResult) -> DetectionResult:
        raise RuntimeError("boom")


def _unbuildable(options: Any) -> _Exploding:
    raise RuntimeError("cannot build")


class BrokenPlugin:
    """A third-party plugin with a detector that raises and one whose factory raises."""

    @hookimpl
    def mpm_register_detectors(self, register: Callable[[DetectorSpec], None]) -> None:
        register(DetectorSpec("exploding", lambda options: _Exploding()))
        register(DetectorSpec("unbuildable", _unbuildable))


@pytest.fixture(scope="module")
def host() -> PluginHost:
    return get_plugin_manager(plugins=[("broken", BrokenPlugin())])


@pytest.fixture(scope="module")
def result(config: Config, host: PluginHost) -> ComparisonResult:
    return compare_detectors(DETECTORS, SCENARIOS, [101], config, host=host)


def _flagged(result: ComparisonResult, scenario: str, run: str, detector: str) -> tuple[str, ...]:
    (record,) = result.select(scenario, run, detector)
    assert record.error is None
    return record.flagged


def test_one_record_per_scenario_seed_run_and_detector(result: ComparisonResult) -> None:
    assert RUN_NAMES[:2] == COMPARED_RUNS
    keys = {(r.scenario, r.seed, r.run, r.detector) for r in result.records}
    assert len(keys) == len(result.records) == len(SCENARIOS) * 1 * 2 * len(DETECTORS)
    assert result.detectors == DETECTORS and result.scenarios == SCENARIOS
    data = result.as_dict()
    assert json.loads(json.dumps(data)) == data
    assert {"detectors", "scenarios", "seeds", "records", "summary", "wall_s"} <= set(data)
    for rec in data["records"]:
        truth = rec["truth"]
        exact = (
            rec["flagged"] == truth["flagged"] and rec["excitation_ok"] == truth["excitation_ok"]
        )
        assert rec["exact"] == (exact and rec["error"] is None)
        assert rec["detection_s"] >= 0.0


def test_truth_per_run(result: ComparisonResult) -> None:
    for r in result.records:
        mismatch_run = r.scenario == "gain-g21" and r.run == "mismatch"
        assert r.truth.flagged == (("g21",) if mismatch_run else ())
        assert r.truth.excitation_ok and r.excitation_ok  # both scenarios step LOAD at 1 h


def test_sensitivity_is_exact_on_gain_g21_and_nominal(result: ComparisonResult) -> None:
    assert _flagged(result, "gain-g21", "mismatch", "sensitivity") == ("g21",)
    for run in COMPARED_RUNS:
        assert _flagged(result, "nominal", run, "sensitivity") == ()
    assert all(r.exact for r in result.records if r.detector == "sensitivity")


def test_a_variant_runs_the_same_plugin_with_its_option_on_top(result: ComparisonResult) -> None:
    assert _flagged(result, "gain-g21", "mismatch", "sensitivity") == ("g21",)
    assert _flagged(result, "gain-g21", "mismatch", VARIANT) == ()


@pytest.mark.parametrize("label", ["sensitivity:threshold", "sensitivity:=1", ":threshold=1"])
def test_a_malformed_variant_is_refused(label: str) -> None:
    with pytest.raises(MpmError, match="--detectors"):
        parse_variant(label)


def test_a_variant_with_an_unknown_option_names_it_before_simulating(
    config: Config, host: PluginHost
) -> None:
    with pytest.raises(ConfigError, match="no_such_option"):
        compare_detectors(["sensitivity:no_such_option=1"], ["nominal"], [101], config, host=host)
    assert parse_variant("partial_correlation:partialling=oe:max_lag=30").overrides == {
        "partialling": "oe",
        "max_lag": 30,
    }


def test_failing_detectors_are_recorded_and_the_others_still_run(result: ComparisonResult) -> None:
    for name, text in (("exploding", "boom"), ("unbuildable", "cannot build")):
        records = [r for r in result.records if r.detector == name]
        assert records and all(r.error and text in r.error and not r.exact for r in records)
    assert all(r.error is None for r in result.records if r.detector in DETECTORS[:2])


def test_markdown_cells_agree_with_the_records(result: ComparisonResult) -> None:
    text = result.to_markdown()
    for name in (*DETECTORS, *SCENARIOS):
        assert name in text
    rows = result.as_dict()["summary"]
    assert [(r["scenario"], r["run"]) for r in rows] == [
        ("gain-g21", "mismatch"),
        ("nominal", "nominal"),
        ("nominal", "mismatch (plant = model)"),
    ]
    for row in rows:
        run = "mismatch" if row["run"].startswith("mismatch") else "nominal"
        assert f"| {row['scenario']} | {row['run']} | {row['truth']} |" in text
        for d in DETECTORS:
            records = result.select(row["scenario"], run, d)
            match = re.match(r"(\d+)/(\d+) exact", row[d])
            assert match, row[d]
            assert int(match[1]) == sum(r.exact for r in records)
            assert int(match[2]) == len(records) == 1
            assert (";" in row[d]) == (not records[0].exact)
            assert f"{row[d]} |" in text
            assert ("failed" in row[d]) == (records[0].error is not None)
            extra = set(records[0].flagged) - set(records[0].truth.flagged)
            assert all("also flags" in row[d] and f"{e} (1x)" in row[d] for e in extra)


def test_same_flags_as_the_study(config: Config, result: ComparisonResult) -> None:
    """compare reproduces run_study's runs: same streams, same windows, same verdicts.

    With ``sensitivity`` the mismatch run flags g21 and the nominal run nothing, so a
    compare that simulated a different window (other stream, plant or model) would
    disagree with the study on at least one of them.
    """
    study = run_study(load_scenario("gain-g21"), config, seed=101)
    flags = {}
    for run in COMPARED_RUNS:
        flagged = tuple(study.report["runs"][run]["detection"]["flagged"])
        assert flagged == _flagged(result, "gain-g21", run, "sensitivity")
        flags[run] = flagged
    assert flags == {"nominal": (), "mismatch": ("g21",)}


def test_unknown_detector_fails_before_simulating(config: Config, host: PluginHost) -> None:
    with pytest.raises(PluginError, match="no detector named 'nope'"):
        compare_detectors(["sensitivity", "nope"], ["nominal"], [101], config, host=host)


def test_parse_seeds() -> None:
    assert parse_seeds("101-105") == (101, 102, 103, 104, 105)
    assert parse_seeds("101, 103-104,110") == (101, 103, 104, 110)
    for bad in ("", "x", "105-101", "-3"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_seeds(bad)


def test_command_prints_json_and_exits_0(capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser(prog="mpm")
    add_compare_command(parser.add_subparsers(dest="command", required=True))
    argv = "compare --detectors cross_correlation --scenarios no-excitation --seeds 101 --json"
    args = parser.parse_args(argv.split())
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scenarios"] == ["no-excitation"] and out["seeds"] == [101]
    (row,) = out["summary"]
    assert row["truth"] == "nothing; excitation check fails"
    assert row["cross_correlation"] == "1/1 exact"
    defaults = parser.parse_args(["compare"])
    assert defaults.seeds == (101, 102, 103, 104, 105) and not defaults.json
