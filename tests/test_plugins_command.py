"""``mpm plugins``: what it lists (provenance, selection, failures) and its exit codes."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from monitor.cli.plugins import add_plugins_command
from tests.plugin_fixtures import GOOD


def run_plugins(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="mpm")
    add_plugins_command(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    code: int = args.func(args)
    return code


@pytest.fixture
def flatline_config(tmp_path: Path) -> Path:
    path = tmp_path / "mpm.toml"
    path.write_text('[analysis]\ndetector = "flatline"\n')
    return path


@pytest.mark.usefixtures("flatline_installed", "only_test_distributions")
def test_plugins_json_lists_provenance_and_selection(
    flatline_config: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Only flatline is installed here: the configuration's excitation check and updater
    # (the bundled defaults) are missing, a configuration problem (exit 1), not a failure.
    assert run_plugins(["plugins", "--json", "--config", str(flatline_config)]) == 1
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] is False and report["failures"] == []
    assert any("analysis.updater: no updater named 'sqp'" in p for p in report["config_problems"])
    assert not any("analysis.detector:" in p for p in report["config_problems"])
    [row] = report["plugins"]
    assert (row["name"], row["distribution"], row["version"], row["module"]) == (
        "flatline",
        "mpm-flatline",
        "0.1",
        "mpm_flatline",
    )
    enabled = {c["name"]: c["enabled"] for c in row["contributions"]}
    assert enabled == {"flatline": True, "flatline_std": False}
    assert report["configured"]["detector"] == {"name": "flatline", "plugin": "flatline"}
    # Only the test distribution is visible here: the default updater has no provider.
    assert report["configured"]["updater"] == {"name": "sqp", "plugin": None}


@pytest.mark.usefixtures("broken_installed", "only_test_distributions")
def test_plugins_text_lists_failures_last_and_exits_1(
    flatline_config: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run_plugins(["plugins", "--config", str(flatline_config)]) == 1
    out = capsys.readouterr().out
    head, tail = out.split("failures (3):")
    assert "broken_import [import]" in tail and "misspelt [validate]" in tail
    assert "broken_register [register]" in tail
    assert "detector         flatline  [enabled]" in head
    assert "excitation check flatline_std  test plugin" in head


def test_plugins_json_in_a_subprocess(flatline_config: Path, tmp_path: Path) -> None:
    code = (
        "import argparse, sys\n"
        "from monitor.cli.plugins import add_plugins_command\n"
        "parser = argparse.ArgumentParser(prog='mpm')\n"
        "add_plugins_command(parser.add_subparsers(dest='command', required=True))\n"
        "args = parser.parse_args(sys.argv[1:])\n"
        "sys.exit(args.func(args))\n"
    )
    paths = [str(GOOD), *filter(None, [os.environ.get("PYTHONPATH")])]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(paths)}
    proc = subprocess.run(
        [sys.executable, "-c", code, "plugins", "--json", "--config", str(flatline_config)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
        check=False,
    )
    report = json.loads(proc.stdout)
    names = {row["name"]: row for row in report["plugins"]}
    assert names["flatline"]["loaded"] and names["flatline"]["path"].startswith(str(GOOD))
    assert proc.returncode == (1 if report["failures"] else 0), proc.stderr
    assert report["configured"]["detector"]["plugin"] == "flatline"
