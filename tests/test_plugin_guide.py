"""The plugin author's guide runs as written: its detector, installed out of tree, in a study.

The guide's two files are taken from the page's text (fenced blocks titled with the
file's path), built into a package directory, installed with pip into a private
target directory as the guide tells a user to try it (``pip install --no-deps
--target DIR``, then ``PYTHONPATH=DIR``), so the test environment stays unchanged.
``mpm study gain-g21 --detector gainfit --json`` then runs in a real process.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from monitor.report import validate_report
from monitor.types import VERDICTS
from sim.model import ELEMENT_NAMES

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "pages" / "plugin-guide.md"
BLOCK = re.compile(r'^```(\w+) title="([^"]+)"\n(.*?)^```$', re.MULTILINE | re.DOTALL)
MAX_DETECTOR_LINES = 55
"""The guide's detector, its typed options and the constructor convention included."""


def guide_files() -> dict[str, str]:
    """``{path: text}`` of every titled code block of the guide."""
    return {m.group(2): m.group(3) for m in BLOCK.finditer(GUIDE.read_text(encoding="utf-8"))}


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The guide's package, pip-installed into a private directory (returned)."""
    files = guide_files()
    assert set(files) == {"mpm_gainfit/__init__.py", "pyproject.toml"}, sorted(files)
    package = tmp_path_factory.mktemp("guide") / "mpm-gainfit"
    for path, text in files.items():
        (package / path).parent.mkdir(parents=True, exist_ok=True)
        (package / path).write_text(text, encoding="utf-8")
    site = package.parent / "site"
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site)]
    subprocess.run([*pip, str(package)], check=True, capture_output=True, timeout=300)
    return site


def test_the_guides_detector_stays_short() -> None:
    lines = guide_files()["mpm_gainfit/__init__.py"].splitlines()
    assert len(lines) <= MAX_DETECTOR_LINES, len(lines)


def mpm(site: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """``PYTHONPATH=site mpm ARGS`` in a real process, as the guide runs it."""
    env = {**os.environ, "PYTHONPATH": str(site), "RERUN": "off"}
    command = [str(Path(sys.executable).parent / "mpm"), *args]
    return subprocess.run(
        command, capture_output=True, text=True, env=env, cwd=cwd, check=False, timeout=300
    )


def test_mpm_plugins_lists_the_installed_detector(installed: Path, tmp_path: Path) -> None:
    proc = mpm(installed, tmp_path, "plugins", "--json")
    assert proc.returncode == 0, proc.stderr
    [row] = [p for p in json.loads(proc.stdout)["plugins"] if p["name"] == "gainfit"]
    assert row["loaded"] and row["distribution"] == "mpm-gainfit"
    assert row["detectors"] == ["gainfit"]
    [listed] = row["contributions"]  # with the options its dataclass declares
    assert listed["name"] == "gainfit" and set(listed["options"]) == {"threshold", "z"}


def test_the_installed_detector_runs_in_a_study(installed: Path, tmp_path: Path) -> None:
    proc = mpm(installed, tmp_path, "study", "gain-g21", "--detector", "gainfit", "--json", "-q")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    validate_report(report)
    assert report["analysis"]["detector"] == "gainfit"
    for run in report["runs"].values():
        detection = run["detection"]
        assert detection["detector"] == "gainfit" and "error" not in detection
        assert detection["score_meaning"] == "|relative gain error|"
        assert set(detection["elements"]) == set(ELEMENT_NAMES)
        assert {e["verdict"] for e in detection["elements"].values()} <= set(VERDICTS)
    # A +50% gain error of g21 is far above the detector's 0.1 threshold and 3 se.
    assert report["runs"]["mismatch"]["detection"]["flagged"] == report["truth"]["mismatched"]
    assert report["runs"]["nominal"]["detection"]["flagged"] == []


def test_a_bad_option_of_the_installed_detector_names_file_and_key(
    installed: Path, tmp_path: Path
) -> None:
    """The guide's options follow the built-ins' convention: a misspelt key and a value
    out of range each stop ``mpm study`` (exit 2) with the file and the key named."""
    for key, value, problem in (("treshold", "0.2", "unknown option"), ("z", "-1", "[0, 100]")):
        config = tmp_path / f"{key}.toml"
        config.write_text(f"[analysis.detectors.gainfit]\n{key} = {value}\n", encoding="utf-8")
        proc = mpm(installed, tmp_path, "study", "gain-g21", "--detector", "gainfit",
                   "--config", str(config), "-q")  # fmt: skip
        assert proc.returncode == 2, proc.stderr
        [line] = proc.stderr.strip().splitlines()
        assert line.startswith(f"mpm: error: {config}: analysis.detectors.gainfit.{key}: "), line
        assert problem in line, line


def test_the_private_install_left_the_environment_alone(installed: Path) -> None:
    from monitor.plugin_manager import get_plugin_manager

    assert (installed / "mpm_gainfit").is_dir()
    assert "gainfit" not in get_plugin_manager().detectors
