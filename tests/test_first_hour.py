"""The smaller traps of a first hour with the live service, each as a real command.

Every test runs ``mpm`` as a process (on a local bus of its own where Zenoh is
involved) and asserts on what a user sees: exit code, the one line on stderr, JSON.
"""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

from monitor.store.database import Store
from tests.local_machine import Machine
from tests.test_service_store import file_finding

WAIT_S = 30.0


def mpm(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "monitor.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
    )


def one_error_line(done: subprocess.CompletedProcess[str]) -> str:
    assert done.returncode == 2, (done.returncode, done.stderr)
    (line,) = done.stderr.strip().splitlines()
    return line


def test_a_misspelt_flag_is_reported_by_its_subcommand_with_a_suggestion() -> None:
    line = one_error_line(mpm("study", "gain-g21", "--sed", "3"))
    assert line.startswith("mpm study: error: unrecognized arguments: --sed 3")
    assert "did you mean '--seed'?" in line and line.endswith("(see mpm study --help)")
    line = one_error_line(mpm("dmeo"))
    assert "did you mean 'demo'?" in line


def test_a_misspelt_plugin_option_gets_a_suggestion(tmp_path: Path) -> None:
    bad = tmp_path / "mpm.toml"
    bad.write_text("[analysis.detectors.sensitivity]\nconfidance = 0.9\n")
    line = one_error_line(mpm("sim", "nominal", "--config", str(bad), "--duration-h", "0.1"))
    assert f"{bad}: analysis.detectors.sensitivity.confidance: unknown option" in line
    assert "did you mean 'confidence'?" in line


def test_mpm_sim_refuses_an_unknown_detector_in_the_shared_config(tmp_path: Path) -> None:
    bad = tmp_path / "mpm.toml"
    bad.write_text('[analysis]\ndetector = "sensitivty"\n')
    line = one_error_line(mpm("sim", "nominal", "--config", str(bad), "--duration-h", "0.1"))
    assert f"{bad}: analysis.detector" in line and "'sensitivty'" in line
    assert "sensitivity" in line  # the registered ones are named


def test_reject_json_prints_the_rejected_proposal_and_its_audit(tmp_path: Path) -> None:
    with Store(tmp_path) as store:
        p = file_finding(store)
    done = mpm("reject", p.id, "--json", "--note", "not now", "--state-dir", str(tmp_path))
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["id"] == p.id and out["state"] == "rejected"
    assert out["audit"][-1]["action"] == "reject" and out["audit"][-1]["note"] == "not now"


def test_wait_for_subscribers_says_what_it_waits_for(tmp_path: Path) -> None:
    machine = Machine(tmp_path)
    try:
        proc = machine.start("sim", "nominal", "--wait-for-subscribers", output=True)
        lines: queue.Queue[str] = queue.Queue()
        assert proc.stdout is not None
        out = proc.stdout
        threading.Thread(target=lambda: [lines.put(x) for x in out], daemon=True).start()
        deadline = time.monotonic() + WAIT_S
        while True:
            event = json.loads(lines.get(timeout=max(deadline - time.monotonic(), 0.1)))
            if event["event"] == "waiting_for_subscribers":
                break
        assert "mpm/mill/cv/LOAD" in event["missing"] and len(event["missing"]) == 9
        proc.terminate()
        proc.wait(15)
        assert proc.stderr is not None
        assert "--wait-for-subscribers: sample 0 held" in proc.stderr.read()
    finally:
        machine.close()


def test_monitor_rrd_help_and_ready_line_name_the_files_written(tmp_path: Path) -> None:
    help_text = " ".join(mpm("monitor", "--help").stdout.split())
    assert "--rrd live.rrd writes live.PLANT.day0000.rrd" in help_text
    machine = Machine(tmp_path)
    try:
        proc = machine.monitor("--rrd", str(tmp_path / "live.rrd"), output=True)
        assert proc.stdout is not None
        ready = json.loads(proc.stdout.readline())
        assert ready["rrd"] == str(tmp_path / "live.PLANT.dayNNNN.rrd")
    finally:
        machine.close()
