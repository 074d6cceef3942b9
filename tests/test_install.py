"""A fresh editable install of the checkout is quiet: no warning from the build backend.

Setuptools warns on an editable install that falls back to a meta path finder (the
packages at the top of the checkout next to other folders); ``pyproject.toml`` maps
them so the install is a plain path entry. The install runs with build isolation, as a
user's ``pip install -e .`` does, into a new virtual environment without pip (the
test's own pip installs into it with ``--python``).
"""

from __future__ import annotations

import re
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
NO_INDEX = re.compile(r"No matching distribution found for setuptools|Could not fetch URL")
BACKEND_WARNING = re.compile(r"Warning\b|meta path finder")


def test_a_fresh_editable_install_prints_no_warning(tmp_path: Path) -> None:
    target = tmp_path / "venv"
    venv.create(target, with_pip=False)
    pip = [sys.executable, "-m", "pip", "--python", str(target / "bin" / "python")]
    done = subprocess.run(
        [*pip, "install", "--no-deps", "--verbose", "--editable", str(ROOT)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    output = done.stdout + done.stderr
    if done.returncode != 0 and NO_INDEX.search(output):
        pytest.skip("the package index is unreachable: build isolation cannot get setuptools")
    assert done.returncode == 0, output[-2000:]
    backend = [line for line in output.splitlines() if line.startswith("  ")]
    assert any("Running command Building editable" in line for line in backend)  # its log
    warnings = [line for line in backend if BACKEND_WARNING.search(line)]
    assert warnings == [], warnings
