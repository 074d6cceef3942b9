"""The analysis worker processes of a real ``mpm monitor``: a killed worker is replaced,
its task run once more (recorded once), and a task whose second worker dies too is
reported as a fault while the daemon goes on.

The detector is a test plugin (written here, found on ``PYTHONPATH`` like any
third-party distribution) that holds each window at a gate until the test opens it and
names the worker process running it, so the test kills exactly the worker holding a
task, with no timing involved.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from monitor.analysis import build_analysis
from monitor.config import load_config
from monitor.errors import ConfigError
from monitor.runtime.pool import ProcessPool
from monitor.runtime.scheduler import Decision
from monitor.runtime.sealing import Sealing
from monitor.runtime.workers import Task, analyse
from monitor.store.database import Store
from monitor.wire.transport import open_session
from tests.live_helpers import RecordedPlant, hub, reap, start_monitor, trajectory_rows
from tests.plugin_fixtures import GOOD
from tests.zenoh_helpers import free_endpoint

GATED = '''
import os, time
from pathlib import Path
from monitor import hookimpl
from monitor.types import DetectorSpec
from mpm_flatline import Flatline, FlatlineOptions


class Gated(Flatline):
    """Flatline's detection, held until ``<gate>/go`` exists; each start leaves a
    ``run-<ns>`` file holding the worker's pid."""

    name = "gated"

    def __init__(self, gate):
        super().__init__(FlatlineOptions(threshold=0.2))
        self.gate = Path(gate)

    def detect(self, window, excitation):
        run = self.gate / f"run-{time.time_ns():020d}"
        tmp = self.gate / f"tmp-{os.getpid()}"
        tmp.write_text(str(os.getpid()))
        tmp.rename(run)  # whole, never read half-written
        parent = os.getppid()
        while not (self.gate / "go").exists():
            if os.getppid() != parent:  # the monitor is gone (a failed test): do not linger
                raise SystemExit(1)
            time.sleep(0.02)
        return super().detect(window, excitation)


@hookimpl
def mpm_register_detectors(register):
    register(DetectorSpec("gated", lambda o: Gated(o["gate"]), "test: a detector held at a gate"))
'''

WAIT_S = 120.0  # generous: worker processes start (spawn, imports) on a loaded machine


def _plugin(root: Path) -> None:
    (root / "mpm_gated").mkdir(parents=True)
    (root / "mpm_gated" / "__init__.py").write_text(GATED)
    info = root / "mpm_gated-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mpm-gated\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[mpm_monitor]\ngated = mpm_gated\n")


def _runs(gate: Path, n: int) -> list[int]:
    """The pids of the first ``n`` detection starts, once there are ``n``."""
    end = time.monotonic() + WAIT_S
    while len(runs := sorted(gate.glob("run-*"))) < n:
        assert time.monotonic() < end, f"{len(runs)} of {n} detections started"
        time.sleep(0.02)
    return [int(p.read_text()) for p in runs[:n]]


def _kill(pid: int) -> None:
    """SIGKILL a worker and wait until it is gone."""
    os.kill(pid, signal.SIGKILL)
    end = time.monotonic() + WAIT_S
    while Path(f"/proc/{pid}").exists() and "zombie" not in _state(pid):
        assert time.monotonic() < end, f"worker {pid} outlived SIGKILL"
        time.sleep(0.02)


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/status").read_text().lower()
    except OSError:
        return "zombie"


def test_killed_workers_are_replaced_and_every_verdict_recorded_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    site, gate, state = tmp_path / "site", tmp_path / "gate", tmp_path / "state"
    _plugin(site)
    gate.mkdir()
    config = tmp_path / "mpm.toml"
    config.write_text(
        f'[analysis]\ndetector = "gated"\n\n[analysis.detectors.gated]\ngate = "{gate}"\n'
    )
    paths = [str(site), str(GOOD), *filter(None, [os.environ.get("PYTHONPATH")])]
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(paths))  # the monitor's and its workers'
    endpoint = free_endpoint()
    rows = trajectory_rows("gain-g21")
    args = ("--config", str(config), "--analysis-workers", "1")
    with open_session(hub(endpoint)) as s:
        plant = RecordedPlant(s, "mill", rows)
        proc, lines = start_monitor(state, endpoint, *args)
        try:
            lines.wait(lambda i: i.get("event") == "plant", timeout=WAIT_S)
            # Window to 540: its worker killed once, the task runs again on the new one.
            plant.publish(545)
            (first,) = _runs(gate, 1)
            _kill(first)
            second = _runs(gate, 2)[1]
            assert second != first
            (gate / "go").touch()
            lines.wait(lambda i: i.get("event") == "verdict", timeout=WAIT_S)
            # Window to 900: both workers that take it are killed; it is reported failed.
            (gate / "go").unlink()
            plant.publish(905)
            held = _runs(gate, 3)[2]
            assert held == second  # the replacement runs the next task
            _kill(held)
            last = _runs(gate, 4)[3]
            assert last not in (first, second)
            _kill(last)
            failed = lines.wait(lambda i: i.get("event") == "analysis_failed", timeout=WAIT_S)
            assert failed["to_seq"] == 900 and "died twice" in failed["error"]
            (gate / "go").touch()
            plant.publish(len(rows))
            lines.wait(
                lambda i: i.get("event") == "verdict" and i["window"]["to_seq"] == 1620,
                timeout=WAIT_S,
            )
            status = subprocess.run(
                [sys.executable, "-m", "monitor.cli", "status", "--connect", endpoint, "--json"],
                capture_output=True,
                text=True,
                timeout=60,
            )
            (health,) = json.loads(status.stdout)
            counters = health["analysis_workers"]
            assert counters["kind"] == "process" and counters["workers"] == 1
            assert counters["workers_lost"] == 3
            assert counters["analyses_retried"] == 2
            assert counters["analyses_failed"] == 1
            assert len(counters["worker_pids"]) == 1
            assert counters["worker_pids"][0] not in (first, second, last)
            text = subprocess.run(
                [sys.executable, "-m", "monitor.cli", "status", "--connect", endpoint],
                capture_output=True,
                text=True,
                timeout=60,
            ).stdout
            assert "analysis workers lost: 3 (replaced); analyses retried 2, failed 1" in text
            printed = [
                i["window"]["to_seq"] for i in lines.matching(lambda i: i.get("event") == "verdict")
            ]
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(30) == 0
        finally:
            reap(proc)
            plant.close()
    assert printed == [540, 1260, 1620]
    with Store(state) as store:
        stored = [v["window"]["to_seq"] for v in store.verdicts("mill")]
    assert stored == [540, 1260, 1620]  # each once; the failed window not at all


def _window_task(plant: str, to_seq: int) -> Task:
    from monitor.config import load_config
    from monitor.study import run_streams, simulate_run
    from monitor.window import Window
    from sim.model import paper_model
    from sim.model_messages import model_message_from_matrix
    from sim.operating_point import PAPER_OPERATING_POINT as OP
    from sim.scenario import load_scenario

    sc = load_scenario("gain-g21")
    model = paper_model()
    traj = simulate_run(sc, sc.plant_model(model), model, load_config(), run_streams(sc.seed)[1])
    window = Window.from_trajectory(traj, model, OP)
    decision = Decision(to_seq=to_seq, from_seq=0, analyse=True, reason="test", last_move_seq=0)
    return Task(plant, decision, window, model_message_from_matrix(model, OP, plant=plant))


def test_worker_processes_give_what_the_daemon_thread_gives() -> None:
    config = load_config()
    analysis = build_analysis(config.analysis, source=config.source)
    tasks = [_window_task(f"p{i}", 1800) for i in range(3)]
    pool = ProcessPool(2, config.analysis, config.source)
    try:
        futures = [pool.submit(t) for t in tasks]
        got = [f.result(timeout=WAIT_S) for f in futures]
        counters = pool.counters()
    finally:
        pool.shutdown()
        assert pool.join(time.monotonic() + 30.0)
    want = analyse(analysis, tasks[0])
    for detection, update in got:
        assert detection.as_dict() == want[0].as_dict()
        assert (update is None) == (want[1] is None)
        if update is not None and want[1] is not None:
            assert update.as_dict() == want[1].as_dict()
    assert counters["workers"] == 2 and counters["workers_lost"] == 0
    assert len(counters["worker_pids"]) == 2 and os.getpid() not in counters["worker_pids"]
    for pid in counters["worker_pids"]:
        assert not Path(f"/proc/{pid}").exists() or "zombie" in _state(pid)


def test_each_plant_comes_back_in_order_and_holds_back_only_itself() -> None:
    from concurrent.futures import Future

    sealing = Sealing.__new__(Sealing)  # only its lists of running analyses are used here
    sealing._queued = set()
    futures: list[Future[int]] = [Future() for _ in range(4)]
    plants = ["a", "a", "b", "b"]
    sealing.running = [
        (_stub(p, i), f) for i, (p, f) in enumerate(zip(plants, futures, strict=True))
    ]
    futures[1].set_result(1)  # a's second is done, its first not: held
    futures[3].set_result(3)  # b's second is done, its first not: held
    assert list(sealing.finished()) == []
    futures[2].set_result(2)
    assert [t.decision.to_seq for t, _ in sealing.finished()] == [2, 3]
    futures[0].set_result(0)
    assert [t.decision.to_seq for t, _ in sealing.finished()] == [0, 1]
    assert sealing.running == []


def _stub(plant: str, seq: int) -> Task:
    from sim.model import paper_model
    from sim.model_messages import model_message_from_matrix
    from sim.operating_point import PAPER_OPERATING_POINT as OP

    decision = Decision(to_seq=seq, from_seq=0, analyse=True, reason="test", last_move_seq=0)
    model = model_message_from_matrix(paper_model(), OP, plant=plant)
    return Task(plant, decision, None, model)  # type: ignore[arg-type]


def test_a_bad_worker_count_is_a_one_line_error(tmp_path: Path) -> None:
    bad = tmp_path / "mpm.toml"
    bad.write_text("[monitor]\nanalysis_workers = -1\n")
    with pytest.raises(ConfigError, match=r"mpm\.toml.*monitor\.analysis_workers.*>= 0"):
        load_config(bad)
    cmd = [sys.executable, "-m", "monitor.cli", "monitor", "--analysis-workers", "many"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--analysis-workers" in proc.stderr
