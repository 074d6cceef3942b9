"""End to end with real processes: ``mpm sim`` and ``mpm monitor --auto-approve`` over Zenoh."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from monitor.demo.json_lines import JsonLines
from monitor.store.database import Store
from tests.live_helpers import reap, start_monitor
from tests.test_service_daemon import check_verdict
from tests.zenoh_helpers import free_endpoint

SIM = [sys.executable, "-m", "monitor.cli", "sim", "gain-g21", "--speed", "3000"]
SIM += ["--duration-h", "6", "--setpoint", "3:LOAD=0.45", "--wait-for-subscribers", "--linger"]
SIM += ["--hold-at-h", "2.5"]
"""At 3000 times real time the plant reaches the 3 h move 3.6 s after the start; a
monitor slowed by other work (load 4 on two cores) approved only after it, left no
move in model 2's windows and so no verdict of model 2. Held at 2.5 h until the
approved model is applied, the second move always comes after the redesign."""


def test_gain_g21_detected_approved_redesigned_then_nothing_flagged(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    sim = subprocess.Popen(
        [*SIM, "--listen", endpoint],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    mon = None
    try:
        assert sim.stdout is not None
        sim_lines = JsonLines(sim.stdout)
        sim_lines.wait(lambda i: i.get("event") == "ready")
        mon, lines = start_monitor(tmp_path, endpoint, "--auto-approve")
        lines.wait(lambda i: i.get("event") == "approved", timeout=120)
        lines.wait(lambda i: i.get("event") == "verdict" and i["model_version"] == 2, timeout=120)
        lines.wait(lambda i: i.get("event") == "verdict" and i["t_h"] >= 5.5, timeout=120)
        verdicts = [i for i in lines.items if i.get("event") == "verdict"]
    finally:
        if mon is not None:
            reap(mon)
        reap(sim)
    before = [v for v in verdicts if v["model_version"] == 1]
    after = [v for v in verdicts if v["model_version"] == 2]
    assert before and after
    for v in before:
        check_verdict(v, {"g21"})
    assert any(v["flagged"] == ["g21"] for v in before)  # what the approval was made of
    with Store(tmp_path) as store:
        v2_from = store.model_versions("mill")[1]["active_from_seq"]
    for v in before:  # a window never mixes models
        assert v["window"]["to_seq"] <= v2_from
    for v in after:
        check_verdict(v, set())  # the redesigned controller's model: nothing to flag
        assert v["window"]["from_seq"] >= v2_from
    with Store(tmp_path) as store:
        (proposal,) = store.proposals(all_states=True)
        assert proposal.state == "applied" and proposal.applied_version == 2
        actions = [d["action"] for d in store.decisions(proposal.id)]
        assert actions[:2] == ["filed", "approve"] and actions[-1] == "applied"
        assert [m["version"] for m in store.model_versions("mill")] == [1, 2]


def test_publisher_killed_and_resumed_monitor_keeps_its_window(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    cmd = [*SIM, "--listen", endpoint, "--state-file", str(tmp_path / "sim.json")]
    sims: list[subprocess.Popen[str]] = []
    mon = None

    def start_sim() -> JsonLines:
        sims.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env))
        out = sims[-1].stdout
        assert out is not None
        lines = JsonLines(out)
        lines.wait(lambda i: i.get("event") == "ready")
        return lines

    try:
        start_sim()
        mon, lines = start_monitor(tmp_path / "state", endpoint)
        lines.wait(lambda i: i.get("event") == "skip" and i["to_seq"] >= 420)  # after the move
        sims[-1].kill()  # SIGKILL mid-transient
        sims[-1].wait(10)
        lines.wait(lambda i: i.get("event") == "publisher_lost", timeout=30)
        start_sim()
        lines.wait(lambda i: i.get("event") == "publisher_back", timeout=30)
        lines.wait(lambda i: i.get("event") == "verdict" and i["t_h"] >= 2.5, timeout=120)
        verdicts = [i for i in lines.items if i.get("event") == "verdict"]
        assert lines.count(lambda i: i.get("event") == "publisher_restarted") == 0
    finally:
        if mon is not None:
            reap(mon)
        for sim in sims:
            reap(sim)
    for v in verdicts:
        check_verdict(v, {"g21"})
        assert v["window"]["from_seq"] == 0  # one window from the start: no gap, no warm-up
    assert [v["window"]["to_seq"] for v in verdicts][:2] == [540, 900]
    with Store(tmp_path / "state") as store:
        assert len(store.proposals(all_states=True)) <= 1
