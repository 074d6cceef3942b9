"""``mpm monitor`` as a real process: restart after SIGKILL, SIGTERM, hostile input, liveliness."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from monitor.demo.json_lines import JsonLines
from monitor.store.database import Store
from monitor.wire.transport import open_session
from tests.live_helpers import RecordedPlant, hub, reap, start_monitor, trajectory_rows
from tests.test_service_daemon import check_verdict
from tests.zenoh_helpers import free_endpoint

HOSTILE = r"""
import sys, json, zenoh
sys.path.insert(0, ".")
from monitor.wire.transport import open_session
from tests.zenoh_helpers import peer
from monitor.wire import payload as pl
endpoint, n, cff0 = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
T = 10.0 / 3600.0
bad = [
    b"", b"{", b"[1, 2]", b'{"schema": 1, "seq": "7", "t_h": 0.0, "value": 1.0}',
    b'{"schema": 1, "seq": 5, "t_h": 0.0, "value": NaN}',
    b'{"schema": 1, "seq": 5, "t_h": 0.0, "value": Infinity}',
    b'{"schema": 9, "seq": 5, "t_h": 0.0, "value": 1.0}',
    pl.encode_sample(3, 0.5, 442.0),            # time not its slot
    pl.encode_sample(10**7, 10**7 * T, 442.0),  # far future
    pl.encode_sample(0, 0.0, cff0),             # duplicate / late (CFF's own value)
    b"\xff\xfe\x00garbage",
]
big = b"x" * 10_000_000
with open_session(peer(connect=endpoint)) as s:
    pubs = {k: s.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
            for k in ("mpm/mill/mv/CFF", "mpm/mill/cv/LOAD", "mpm/mill/sp/LOAD",
                      "mpm/mill/mv/BOGUS", "mpm/mill/bogus/x")}
    names = list(pubs)
    import time
    end = time.monotonic() + 20
    while not all(p.matching_status.matching for p in pubs.values()):
        assert time.monotonic() < end, "the monitor never matched"
        time.sleep(0.01)
    # the 10 MB put first: the small ones after it carry it through before the session
    # closes (put last, it was lost once at the close, under load)
    pubs["mpm/mill/cv/LOAD"].put(big)
    for i in range(n):
        pubs[names[i % len(names)]].put(bad[i % len(bad)])
    print(json.dumps({"sent": n + 1}), flush=True)
"""


EXIT_BOUND_S = 15.0  # process exit after SIGTERM, generous: a loaded machine's scheduling


def stop(proc: subprocess.Popen[str], lines: JsonLines) -> float:
    """SIGTERM; the daemon's own shutdown time (signal -> state flushed, session closed).

    That is what the 2 s requirement is about; the process exit around it (interpreter,
    OS) is only bounded generously, so a loaded CI machine does not flake.
    """
    proc.send_signal(signal.SIGTERM)
    proc.wait(EXIT_BOUND_S)
    stopped = lines.wait(lambda i: i.get("event") == "stopped", timeout=EXIT_BOUND_S)
    return float(stopped["shutdown_s"])


def verdict_windows(state_dir: Path) -> list[dict[str, Any]]:
    with Store(state_dir) as store:
        return store.verdicts("mill")


def test_sigkill_restart_loses_and_duplicates_nothing(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    rows = trajectory_rows("gain-g21")
    procs: list[subprocess.Popen[str]] = []
    with open_session(hub(endpoint)) as session:
        plant = RecordedPlant(session, "mill", rows)
        try:
            proc, lines = start_monitor(tmp_path, endpoint)
            procs.append(proc)
            lines.wait(lambda i: i.get("event") == "plant")
            plant.publish(700)
            lines.wait(lambda i: i.get("event") == "verdict")  # stored before it is printed
            assert lines.count(lambda i: i.get("event") == "proposal") == 1
            proc.kill()  # SIGKILL: nothing flushed on purpose
            proc.wait(10)
            plant.publish(1000)  # the plant runs on while the monitor is down
            proc, lines = start_monitor(tmp_path, endpoint)
            procs.append(proc)
            back = lines.wait(lambda i: i.get("event") == "plant")
            assert back["resume_analysed_seq"] == 540
            assert back["backfill"] == {"from_seq": 0, "to_seq": 1000}
            plant.publish(len(rows))
            lines.wait(lambda i: i.get("event") == "verdict" and i["window"]["to_seq"] == 1620)
            assert lines.count(lambda i: i.get("event") == "verdict") == 3  # 900, 1260, 1620
            assert stop(proc, lines) < 2.0
            assert proc.returncode == 0
            assert lines.count(lambda i: i.get("event") == "stopped") == 1
            assert plant.approved == []  # nobody approved: nothing reached the controller
        finally:
            for p in procs:
                reap(p)
            plant.close()
    verdicts = verdict_windows(tmp_path)
    assert [v["window"]["to_seq"] for v in verdicts] == [540, 900, 1260, 1620]
    for v in verdicts:
        check_verdict(v, {"g21"})
        assert v["flagged"] == ["g21"]
    with Store(tmp_path) as store:
        props = store.proposals(all_states=True)
        assert len(props) == 1 and props[0].findings == 4
        assert [d["action"] for d in store.decisions(props[0].id)] == ["filed"]


def test_hostile_samples_are_counted_and_change_no_verdict(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    rows = trajectory_rows("gain-g21")
    with open_session(hub(endpoint)) as session:
        plant = RecordedPlant(session, "mill", rows)
        proc, lines = start_monitor(tmp_path, endpoint)
        try:
            lines.wait(lambda i: i.get("event") == "plant")
            plant.publish(400)
            hostile = subprocess.run(
                # seq 0 with CFF's value: a true duplicate (another value for a held
                # seq is a conflict, which keeps analyses off it: tests/test_conflicts.py)
                [sys.executable, "-c", HOSTILE, endpoint, "10000", repr(float(rows[0, 0]))],
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert json.loads(hostile.stdout)["sent"] == 10001, hostile.stderr
            plant.publish(len(rows))
            lines.wait(lambda i: i.get("event") == "verdict" and i["window"]["to_seq"] == 1620)
            status = subprocess.run(
                [sys.executable, "-m", "monitor.cli", "status", "--json", "--connect", endpoint],
                capture_output=True,
                text=True,
                timeout=30,
            )
            assert status.returncode == 0, status.stderr
            (health,) = json.loads(status.stdout)
            assert stop(proc, lines) < 2.0
        finally:
            reap(proc)
            plant.close()
    dropped = health["dropped"]
    print("dropped by reason", dropped)
    assert health["plant"] == "mill" and health["gaps"] == 0
    assert health["dropped_total"] == 10001  # every hostile sample, once; no clean one
    for reason in ("malformed", "schema", "non_finite", "oversized", "out_of_order"):
        assert dropped[reason] > 0, reason
    assert dropped["unknown_key"] > 0 and dropped["future"] > 0
    assert dropped["duplicate"] + dropped["late"] > 0
    verdicts = verdict_windows(tmp_path)
    clean = [  # the same stream without the hostile samples gives these (other test)
        540,
        900,
        1260,
        1620,
    ]
    assert [v["window"]["to_seq"] for v in verdicts] == clean
    for v in verdicts:
        check_verdict(v, {"g21"})
        assert v["flagged"] == ["g21"]


@pytest.mark.parametrize("when", ["running"])
def test_dead_publisher_is_noticed_and_picked_up_again(tmp_path: Path, when: str) -> None:
    endpoint = free_endpoint()
    rows = trajectory_rows("gain-g21")
    with open_session(hub(endpoint)) as session:
        plant = RecordedPlant(session, "mill", rows)
        proc, lines = start_monitor(tmp_path, endpoint)
        try:
            lines.wait(lambda i: i.get("event") == "plant")
            plant.publish(300)
            plant.token.undeclare()
            lines.wait(lambda i: i.get("event") == "publisher_lost")
            plant.publish(600)  # samples while it was "gone" still count
            plant.token = session.liveliness().declare_token(plant.k.alive_controller)
            lines.wait(lambda i: i.get("event") == "publisher_back")
            plant.publish(len(rows))
            v = lines.wait(lambda i: i.get("event") == "verdict")
            assert v["flagged"] == ["g21"]
            assert stop(proc, lines) < 2.0
        finally:
            reap(proc)
            plant.close()
