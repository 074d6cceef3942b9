"""The study reproduces the paper's closed-loop picture with the default controller."""

from __future__ import annotations

import json
import subprocess
import sys

import jsonschema
import numpy as np
import pytest

from monitor.metrics import load_settling_h
from monitor.report import report_schema, validate_report
from sim.closed_loop import Trajectory
from sim.model import CV_NAMES
from sim.operating_point import PAPER_OPERATING_POINT as OP
from sim.scenario import bundled_scenarios

LOAD = CV_NAMES.index("LOAD")


def settling_or_inf(value: float | None) -> float:
    """Null reads as 'more than 9 h'."""
    return float("inf") if value is None else value


def test_nominal_load_follows_the_step_and_mvs_keep_bounds(study):
    result = study("nominal")
    traj = result.runs["nominal"].trajectory
    t = traj.t_h
    before = traj.y_true[(t > 0.5) & (t < 1.0), LOAD]
    late = traj.y_true[t > 4.0, LOAD]
    assert np.all(np.abs(before - 0.45) < 0.002)
    assert abs(np.mean(late) - 0.50) < 0.002
    assert np.all(traj.u >= OP.u_min) and np.all(traj.u <= OP.u_max)
    bounds = result.report["runs"]["nominal"]["closed_loop"]
    assert bounds["mv_within_bounds"] is True
    # Noise-free CVs stay inside their bounds, or the slack the MPC used is reported.
    over = np.maximum(traj.y_true - OP.y_max, 0).max(axis=0)
    for cv, v in zip(CV_NAMES, over, strict=True):
        assert bounds["cv_violation_max"][cv] == pytest.approx(v, abs=1e-12)
        if v > 1e-6:
            assert bounds["slack_max"][cv] > 0


def test_default_controller_moves_cff_and_sfw_in_the_nominal_step(study):
    exc = study("gain-g21").report["runs"]["nominal"]["mv_excursion"]
    assert exc["CFF"] >= 20.0
    assert exc["SFW"] >= 20.0


def test_gain_mismatch_slows_load_and_the_update_restores_it(study):
    runs = study("gain-g21").report["runs"]
    nominal = settling_or_inf(runs["nominal"]["load_settling_h"])
    mismatch = settling_or_inf(runs["mismatch"]["load_settling_h"])
    updated = settling_or_inf(runs["updated"]["load_settling_h"])
    assert nominal < 3.0
    assert mismatch >= 2.0 * nominal
    assert abs(updated - nominal) <= 0.15 * nominal
    # The update came from the configured updater, not from the truth.
    update = runs["mismatch"]["update"]
    assert update["updater"] == "sqp" and set(update["elements"]) == {"g21"}
    assert update["elements"]["g21"]["k"] == pytest.approx(1.0725e-3, rel=0.02)
    assert runs["updated"]["detection"]["flagged"] == []


def test_the_true_model_restores_nominal_performance(config):
    """With the true parameters (an oracle) the step test is within 15% of nominal."""
    from sim.closed_loop import step_test
    from sim.model import paper_model
    from sim.scenario import load_scenario

    model = paper_model()
    plant = load_scenario("gain-g21").plant_model(model)
    nominal = load_settling_h(step_test(model, model, config.controller, OP))
    oracle = load_settling_h(step_test(plant, plant, config.controller, OP))
    assert nominal is not None and oracle is not None
    assert abs(oracle - nominal) <= 0.15 * nominal


def test_no_excitation_makes_no_update(study):
    report = study("no-excitation").report
    assert report["runs"]["mismatch"]["detection"]["excitation"]["ok"] is False
    assert "update" not in report["runs"]["mismatch"]
    assert "updated" not in report["runs"]


def test_settling_time_definition():
    t = np.arange(10) * 1.0
    y = np.zeros((10, 3))
    y[:, LOAD] = [0.45, 0.45, 0.47, 0.499, 0.5005, 0.502, 0.4995, 0.5, 0.5, 0.5]
    traj = Trajectory(
        t, y, y, np.zeros((10, 3)), y, np.zeros((10, 3)), np.zeros(10), np.zeros(10, bool)
    )
    assert load_settling_h(traj, step_at_h=1.0) == pytest.approx(6.0 - 1.0)
    y[-1, LOAD] = 0.49
    assert load_settling_h(traj, step_at_h=1.0) is None


@pytest.mark.parametrize("name", bundled_scenarios())
def test_every_bundled_scenario_report_is_schema_valid(study, name):
    report = study(name).report
    validate_report(report)
    assert report["scenario"] == name
    assert set(report["runs"]) >= {"nominal", "mismatch"}
    # A round trip through JSON keeps it valid (no numpy types, no NaN).
    jsonschema.validate(json.loads(json.dumps(report, allow_nan=False)), report_schema())


def test_schema_rejects_a_broken_report(study):
    report = json.loads(json.dumps(study("nominal").report))
    del report["runs"]["nominal"]["mv_excursion"]
    with pytest.raises(jsonschema.ValidationError):
        validate_report(report)


def test_cli_study_writes_a_valid_report(tmp_path):
    out = tmp_path / "report.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "monitor.cli",
            "study",
            "nominal",
            "--noise-scale",
            "0",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(out.read_text())
    validate_report(report)
    assert report["noise_scale"] == 0.0
    assert "LOAD settling" in proc.stdout


def test_cli_reports_bad_scenario_with_file_and_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nduration_h = 5.0\nseed = 1\nwhat = 3\n')
    proc = subprocess.run(
        [sys.executable, "-m", "monitor.cli", "study", str(bad)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert str(bad) in proc.stderr and "what" in proc.stderr


def test_cli_reports_bad_plugin_option_with_file_table_and_key(tmp_path):
    bad = tmp_path / "mpm.toml"
    bad.write_text(
        '[analysis]\ndetector = "partial_correlation"\n'
        "[analysis.detectors.partial_correlation]\nthreshhold = 0.3\n"
    )
    proc = subprocess.run(
        [sys.executable, "-m", "monitor.cli", "study", "nominal", "--config", str(bad)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert str(bad) in proc.stderr
    assert "analysis.detectors.partial_correlation" in proc.stderr
    assert "threshhold" in proc.stderr
