"""A first-time user's path: every case seen on a fresh clone, as a named regression test.

The CLI runs in-process (``monitor.cli.main.main`` with captured output) unless the case
needs a real process. A bad input must give exit 2 and one line on stderr naming the
file (or flag) and the key; a good one exit 0 and a strict-JSON report.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from monitor.cli.main import build_parser, main
from monitor.config import default_config_text, load_config
from monitor.errors import ConfigError
from monitor.report import validate_report
from monitor.threads import ENV_VAR
from sim.scenario import load_scenario

BASE = 'name = "x"\nduration_h = 0.5\nseed = 1\n'

Cli = Callable[..., tuple[int, str, str]]


@pytest.fixture
def cli(capsys: pytest.CaptureFixture[str]) -> Cli:
    """``cli(*args)``: ``mpm`` in-process, returning (exit code, stdout, stderr)."""

    def run(*args: str) -> tuple[int, str, str]:
        code = main(list(args))
        out, err = capsys.readouterr()
        return code, out, err

    return run


def _file(tmp_path: Path, text: str | bytes, name: str = "s.toml") -> str:
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return str(path)


def assert_bad_input(result: tuple[int, str, str], *needles: str) -> str:
    """Exit 2, nothing on stdout, one line on stderr holding every needle."""
    code, out, err = result
    assert code == 2, (code, out, err)
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


# -- tracebacks seen ----------------------------------------------------------------


def test_non_utf8_scenario_and_config_are_named(cli: Cli, tmp_path: Path) -> None:
    scen = _file(tmp_path, b'name = "\xff"\nduration_h = 1.0\nseed = 1\n')
    assert_bad_input(cli("study", scen, "-q"), scen, "UTF-8")
    conf = _file(tmp_path, b"[controller]\n# \xfe\n", "c.toml")
    assert_bad_input(cli("study", "nominal", "--config", conf, "-q"), conf, "UTF-8")


@pytest.mark.parametrize("duration", ["1e9", "1e6", "1e4"])
def test_huge_duration_is_refused_before_any_allocation(
    cli: Cli, tmp_path: Path, duration: str
) -> None:
    scen = _file(tmp_path, f'name = "x"\nduration_h = {duration}\nseed = 1\n')
    assert_bad_input(cli("study", scen, "-q"), scen, "duration_h", "<= 48")


def test_duration_shorter_than_a_sample_is_refused(cli: Cli, tmp_path: Path) -> None:
    scen = _file(tmp_path, 'name = "x"\nduration_h = 0.0001\nseed = 1\n')
    assert_bad_input(cli("study", scen, "-q"), scen, "duration_h", ">= 0.1")


def test_huge_delay_factor_is_refused(cli: Cli, tmp_path: Path) -> None:
    scen = _file(tmp_path, BASE + '[[mismatch]]\nelement = "g21"\ndelay = 1e6\n')
    assert_bad_input(cli("study", scen, "-q"), scen, "mismatch[0].delay")


def test_delay_beyond_the_prediction_horizon_is_refused(cli: Cli, tmp_path: Path) -> None:
    # 3 h added to g11's delay: beyond the default horizon of 800 samples (2.2 h).
    scen = _file(tmp_path, BASE + '[[mismatch]]\nelement = "g11"\ndelay_add_h = 3.0\n')
    line = assert_bad_input(cli("study", scen, "-q"), scen, "mismatch[0].delay_add_h")
    assert "controller.prediction_horizon" in line


def test_huge_prediction_horizon_is_refused(cli: Cli, tmp_path: Path) -> None:
    conf = _file(tmp_path, "[controller]\nprediction_horizon = 100000000\n", "c.toml")
    assert_bad_input(
        cli("study", "nominal", "--config", conf, "-q"), conf, "controller.prediction_horizon"
    )


def test_too_many_free_moves_are_refused(cli: Cli, tmp_path: Path) -> None:
    conf = _file(tmp_path, "[controller]\ncontrol_horizon = 800\nblock = 1\n", "c.toml")
    assert_bad_input(cli("study", "nominal", "--config", conf, "-q"), conf, "controller.block")


def test_negative_seed_is_a_one_line_flag_error(cli: Cli) -> None:
    assert_bad_input(cli("study", "nominal", "--seed", "-1"), "--seed")


def test_out_in_a_missing_directory_fails_before_the_study(cli: Cli, tmp_path: Path) -> None:
    line = assert_bad_input(cli("study", "nominal", "--out", str(tmp_path / "no" / "r.json")))
    assert "--out" in line and "does not exist" in line


def test_out_that_is_a_directory_fails_before_the_study(cli: Cli, tmp_path: Path) -> None:
    line = assert_bad_input(cli("study", "nominal", "--out", str(tmp_path)))
    assert "--out" in line and "directory" in line


# -- wrong output with exit 0 seen --------------------------------------------------


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "-1", "1e300"])
def test_non_finite_or_negative_noise_scale_is_refused(cli: Cli, value: str) -> None:
    assert_bad_input(cli("study", "nominal", f"--noise-scale={value}"), "--noise-scale")


def test_huge_gain_is_refused(cli: Cli, tmp_path: Path) -> None:
    scen = _file(tmp_path, BASE + '[[mismatch]]\nelement = "g21"\ngain = 1e300\n')
    assert_bad_input(cli("study", scen, "-q"), scen, "mismatch[0].gain", "<= 1000")


def test_confidence_outside_zero_one_is_refused(cli: Cli, tmp_path: Path) -> None:
    conf = _file(tmp_path, "[analysis.detectors.sensitivity]\nconfidence = 2.0\n", "c.toml")
    line = assert_bad_input(
        cli("study", "nominal", "--config", conf, "-q"),
        conf,
        "analysis.detectors.sensitivity.confidence",
        "(0, 1)",
    )
    assert line.count("sensitivity") == 1  # the plugin's name said once


def test_setpoint_outside_cv_limits_needs_an_explicit_key(cli: Cli, tmp_path: Path) -> None:
    text = BASE + "[[setpoint]]\nat_h = 0.1\nLOAD = 0.55\n"
    scen = _file(tmp_path, text)
    line = assert_bad_input(cli("study", scen, "-q"), scen, "setpoint[0].LOAD", "outside_limits")
    assert "[0.3, 0.5]" in line
    meant = _file(tmp_path, text + "outside_limits = true\n", "meant.toml")
    assert load_scenario(meant).setpoints[0].values["LOAD"] == 0.55


def test_two_mismatch_entries_for_one_element_are_refused(cli: Cli, tmp_path: Path) -> None:
    entry = '[[mismatch]]\nelement = "g21"\ngain = 1.1\n'
    scen = _file(tmp_path, BASE + entry * 10_000)
    assert_bad_input(cli("study", scen, "-q"), scen, "mismatch[1].element", "mismatch[0]")


@pytest.mark.parametrize("table", ["setpoint", "disturbance"])
def test_event_after_the_end_of_the_run_is_refused(cli: Cli, tmp_path: Path, table: str) -> None:
    body = "LOAD = 0.5\n" if table == "setpoint" else 'cv = "LOAD"\nkind = "step"\nsize = 0.01\n'
    scen = _file(tmp_path, BASE + f"[[{table}]]\nat_h = 9.0\n" + body)
    assert_bad_input(cli("study", scen, "-q"), scen, f"{table}[0].at_h", "duration_h")


def test_options_of_unselected_plugins_are_checked(cli: Cli, tmp_path: Path) -> None:
    conf = _file(tmp_path, "[analysis.detectors.partial_correlation]\nthreshhold = 0.3\n", "c.toml")
    assert_bad_input(
        cli("study", "nominal", "--config", conf, "-q"),
        conf,
        "analysis.detectors.partial_correlation.threshhold",
        "allowed: ",
    )


def test_table_for_a_plugin_that_does_not_exist_is_refused(cli: Cli, tmp_path: Path) -> None:
    conf = _file(tmp_path, "[analysis.detectors.flatlin]\nx = 1\n", "c.toml")
    assert_bad_input(
        cli("study", "nominal", "--config", conf, "-q"),
        conf,
        "analysis.detectors.flatlin",
        "sensitivity",
    )


def test_plugins_command_fails_for_a_missing_detector(cli: Cli, tmp_path: Path) -> None:
    conf = _file(tmp_path, '[analysis]\ndetector = "nope"\n', "c.toml")
    code, out, _err = cli("plugins", "--config", conf)
    assert code == 1
    assert "analysis.detector" in out and "'nope'" in out
    code, out, _err = cli("plugins", "--config", conf, "--json")
    report = json.loads(out)
    assert code == 1 and report["ok"] is False and report["config_problems"]


def test_plugins_command_passes_the_bundled_configuration(cli: Cli) -> None:
    code, out, _err = cli("plugins", "--json")
    assert code == 0 and json.loads(out)["config_problems"] == []


# -- unclear messages seen ----------------------------------------------------------


def test_directory_fifo_and_dev_null_say_what_they_are(cli: Cli, tmp_path: Path) -> None:
    assert_bad_input(cli("study", str(tmp_path), "-q"), str(tmp_path), "directory")
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    assert_bad_input(cli("study", str(fifo), "-q"), str(fifo), "FIFO")
    assert_bad_input(cli("study", "/dev/null", "-q"), "/dev/null", "not a regular file")


def test_bad_detector_name_names_the_file_and_key(cli: Cli, tmp_path: Path) -> None:
    conf = _file(tmp_path, '[analysis]\ndetector = "nope"\n', "c.toml")
    assert_bad_input(
        cli("study", "nominal", "--config", conf, "-q"), conf, "analysis.detector", "sensitivity"
    )
    assert_bad_input(cli("study", "nominal", "--detector", "nope", "-q"), "--detector", "'nope'")


def test_bom_is_accepted(tmp_path: Path) -> None:
    scen = _file(tmp_path, b"\xef\xbb\xbf" + BASE.encode())
    assert load_scenario(scen).duration_h == 0.5


def test_misspelt_required_key_says_so(cli: Cli, tmp_path: Path) -> None:
    scen = _file(tmp_path, 'name = "x"\nduraton_h = 1.0\nseed = 1\n')
    assert_bad_input(cli("study", scen, "-q"), scen, "duration_h", "'duraton_h'", "misspelling")


def test_misspelt_optional_key_suggests_the_right_one(tmp_path: Path) -> None:
    scen = _file(tmp_path, BASE + '[[mismatch]]\nelement = "g21"\ngian = 1.5\n')
    with pytest.raises(ConfigError, match=r"mismatch\[0\]\.gian: unknown key .*'gain'"):
        load_scenario(scen)


# -- silence and noise seen ---------------------------------------------------------


def test_study_prints_a_summary_with_units_and_progress(cli: Cli) -> None:
    code, out, err = cli("study", "gain-g21", "--seed", "101")
    assert code == 0, err
    assert not out.lstrip().startswith("{")  # a summary, not 1,000 lines of JSON
    assert "m3/h" in out and "t/h" in out and "LOAD settling" in out
    assert re.search(r"update \(sqp\) g21: k [0-9.e-]+ \(was [0-9.e-]+, true [0-9.e-]+\)", out)
    assert "CV bounds exceeded: LOAD by" in out  # the mismatch run exceeds LOAD's bound
    progress = [line for line in err.splitlines() if line.startswith("mpm study gain-g21: [")]
    assert len(progress) >= 7 and progress[-1].startswith("mpm study gain-g21: [10/10]")


def test_study_json_flag_prints_strict_json(cli: Cli, tmp_path: Path) -> None:
    scen = _file(tmp_path, BASE)
    code, out, err = cli("study", scen, "--json", "-q")
    assert code == 0, err
    report = json.loads(out, parse_constant=lambda c: pytest.fail(f"{c} in the report"))
    validate_report(report)
    assert err == ""


# -- BLAS threads -------------------------------------------------------------------


def test_bad_thread_setting_is_a_one_line_error(cli: Cli, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(ENV_VAR, "many")
    assert_bad_input(cli("scenarios"), ENV_VAR)


# -- docs ---------------------------------------------------------------------------


def test_bundled_config_names_only_commands_that_exist() -> None:
    parser = build_parser()
    commands = set(parser._subparsers._group_actions[0].choices)  # type: ignore[union-attr]
    named = set(re.findall(r"`mpm (\w+)", default_config_text()))
    assert named and named <= commands, named - commands


def test_bundled_config_loads_and_every_bundled_scenario_is_within_bounds() -> None:
    load_config()
    for name in ("nominal", "gain-g21", "g11-multi", "tau-g21-g23", "no-excitation"):
        load_scenario(name)


def test_a_real_process_gives_one_line_and_no_traceback(tmp_path: Path) -> None:
    scen = _file(tmp_path, b"\x00\x01\x02 not toml \xff")
    proc = subprocess.run(
        [sys.executable, "-m", "monitor.cli", "study", scen],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert len(proc.stderr.strip().splitlines()) == 1 and scen in proc.stderr


@pytest.mark.parametrize(
    "path",
    [
        ("noise_scale",),
        ("analysis",),
        ("controller",),
        ("truth", "elements"),
        ("timing", "mpc_step_ms_p95"),
        ("timing", "detection_s"),
        ("runs", "nominal", "closed_loop"),
        ("runs", "nominal", "step_test"),
        ("runs", "mismatch", "update", "objective_after"),
        ("runs", "mismatch", "update", "validation"),
        ("runs", "mismatch", "closed_loop", "qp_active_fraction"),
    ],
)
def test_schema_requires_what_the_readme_lists(
    study: Callable[..., object], path: tuple[str, ...]
) -> None:
    import jsonschema

    report = json.loads(json.dumps(study("gain-g21").report))  # type: ignore[attr-defined]
    node = report
    for key in path[:-1]:
        node = node[key]
    del node[path[-1]]
    with pytest.raises(jsonschema.ValidationError):
        validate_report(report)
