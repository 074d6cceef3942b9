"""A late approval in the by-hand walk-through still gets an analysis on the new model.

The walk-through's ``mpm sim gain-g21 --speed 300 --hold-at-h 2`` leaves a user only
seconds between the proposal and the second LOAD move; the hold keeps the plant at 2 h
until an approved model arrives, so an engineer who approves long after the proposal
still sees model v2 analysed on the move. Real processes on a local bus of their own.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from monitor.demo.json_lines import JsonLines
from monitor.store.database import Store
from tests.local_machine import PROPOSAL_BOUND_S, Machine
from tests.test_service_daemon import check_verdict
from tests.zenoh_helpers import wait_for

START_S = 30.0
LATE_S = 20.0
"""How long past the hold the engineer waits before approving: longer than the 18 s the
unheld walk-through left between the proposal and the second move."""


def test_an_approval_long_after_the_proposal_is_analysed_on_model_v2(tmp_path: Path) -> None:
    machine = Machine(tmp_path)
    log = (tmp_path / "monitor.stderr").open("w")
    try:
        sim = machine.start(
            "sim", "gain-g21", "--speed", "300", "--hold-at-h", "2",
            "--setpoint", "3:LOAD=0.45", output=True,
        )  # fmt: skip
        assert sim.stdout is not None
        sim_lines = JsonLines(sim.stdout)
        sim_lines.wait("ready", timeout=START_S)
        monitor = subprocess.Popen(
            [sys.executable, "-m", "monitor.cli", "monitor", "--state-dir", str(machine.state)],
            stdout=subprocess.PIPE, stderr=log, text=True, env=machine.env,
        )  # fmt: skip
        machine.procs.append(monitor)
        assert monitor.stdout is not None
        lines = JsonLines(monitor.stdout)

        def pending() -> bool:
            return any(p["state"] == "pending" for p in machine.proposals())

        wait_for(pending, timeout=PROPOSAL_BOUND_S, what="a pending proposal")
        (proposal,) = machine.proposals()
        assert proposal["flagged"] == ["g21"]
        held = sim_lines.wait("holding", timeout=PROPOSAL_BOUND_S)
        time.sleep(LATE_S)  # the engineer takes their time
        assert sim.poll() is None and held["t_h"] < 3.0  # still before the second move
        approved = machine.run(
            "approve", proposal["id"], "--confirm", "--timeout", "30",
            "--state-dir", str(machine.state),
        )  # fmt: skip
        assert approved.returncode == 0, approved.stderr
        after = lines.wait(
            lambda i: i.get("event") == "verdict" and i["model_version"] == 2,
            timeout=PROPOSAL_BOUND_S,
        )
    finally:
        machine.close()
        log.close()
    check_verdict(after, set())
    assert after["flagged"] == []
    with Store(machine.state) as store:
        v2_from = store.model_versions("mill")[1]["active_from_seq"]
        (stored,) = store.proposals(all_states=True)
    assert after["window"]["from_seq"] >= v2_from
    assert stored.state == "applied" and stored.applied_version == 2
