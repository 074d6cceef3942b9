"""``mpm demo S --json`` answers on every bundled scenario: one JSON object, the stated
exit code, a bounded time; two demos at once; a failing child's last lines.

Exit codes as ``mpm demo --help`` states them: 0 when a proposal was approved and the
analysis after the redesign flags nothing, 1 otherwise (nothing detected, not
excited, an approval the gate or the controller refused, a failure). Which outcome a
scenario must reach is read from its file, not from the detector: without a set-point
move there is nothing to excite the plant.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from sim.scenario import bundled_scenarios, load_scenario

DEMO_BOUND_S = 120.0
"""A hang detector, not a speed claim: the issue's target is 60 s, measured in the output."""


def demo(tmp: Path, *args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "monitor.cli", "demo", "--json", "--state-dir", str(tmp)]
    return subprocess.Popen(
        [*cmd, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )


def finish(proc: subprocess.Popen[str]) -> tuple[int, dict[str, Any], str]:
    t0 = time.monotonic()
    out, err = proc.communicate(timeout=DEMO_BOUND_S)
    print(f"mpm demo answered in {time.monotonic() - t0:.1f} s")
    report = json.loads(out)  # exactly one JSON object: anything else fails here
    assert isinstance(report, dict)
    return proc.returncode, report, err


@pytest.mark.parametrize("name", sorted(bundled_scenarios()))
def test_demo_answers_on_every_bundled_scenario(tmp_path: Path, name: str) -> None:
    code, report, err = finish(demo(tmp_path, name))
    assert report["scenario"] == name, err[-2000:]
    outcomes = ("detected", "nothing-detected", "not-excited", "approval-refused")
    assert report["outcome"] in outcomes, err[-2000:]
    ok = report["approved"] and not report.get("after_redesign_flagged")
    assert code == (0 if ok else 1), err[-2000:]
    if not load_scenario(name).setpoints:
        assert report["outcome"] == "not-excited" and report["analyses"] == 0
        assert "set-point" in report["reason"]
    if report["outcome"] == "approval-refused":  # flagged, but the checks refused it
        assert report["approved"] is False and report["detected"] and report["proposal"]["id"]
        assert "refused" in report["reason"] and code == 1
        assert f"demo: {report['outcome']}: {report['reason']}" in err
    elif report["outcome"] != "detected":
        assert report["approved"] is False and report["detected"] == []
        assert f"demo: {report['outcome']}: {report['reason']}" in err


def test_two_demos_started_together_both_succeed(tmp_path: Path) -> None:
    procs = [demo(tmp_path, "gain-g21"), demo(tmp_path, "gain-g21")]
    results = [finish(p) for p in procs]
    assert [code for code, _, _ in results] == [0, 0], [err[-1500:] for _, _, err in results]
    dirs = {r["state_dir"] for _, r, _ in results}
    assert len(dirs) == 2 and all(Path(d).parent == tmp_path for d in dirs)


def _child_running(parent: int, word: str) -> int | None:
    """The pid of a child of ``parent`` whose command line holds ``word``."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if int(fields[1]) == parent and word.encode() in cmdline:
            return int(stat.parent.name)
    return None


def test_a_failing_child_gives_one_json_object_exit_1_and_its_last_lines(tmp_path: Path) -> None:
    proc = demo(tmp_path, "gain-g21")
    deadline = time.monotonic() + DEMO_BOUND_S
    while (pid := _child_running(proc.pid, "monitor")) is None:
        assert proc.poll() is None and time.monotonic() < deadline, "no monitor child seen"
        time.sleep(0.02)
    os.kill(pid, signal.SIGKILL)  # the monitor crashes
    code, report, err = finish(proc)
    assert code == 1
    assert report["outcome"] == "failed" and report["scenario"] == "gain-g21"
    assert "mpm monitor: " in report["error"] and "exited with code -9" in report["error"]
    assert "exited with code -9" in err
