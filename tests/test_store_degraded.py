"""A store that cannot write loses no finding: ``mpm monitor`` as a real process whose
file-size limit (``RLIMIT_FSIZE``, set from outside with ``prlimit``) is cut to one byte
before its first analysis and lifted after its second.

Meanwhile the analyses go on, health and ``mpm status`` say the store is degraded, and
the writes wait in memory; once the limit is lifted they are written, in order, and
the g21 proposal, both verdicts and the resume position are in the store file.
"""

from __future__ import annotations

import json
import resource
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import zenoh

from monitor.store.database import Store
from monitor.wire.transport import open_session
from tests.live_helpers import RecordedPlant, hub, reap, start_monitor, trajectory_rows
from tests.zenoh_helpers import free_endpoint, wait_for

pytestmark = pytest.mark.skipif(not hasattr(resource, "prlimit"), reason="needs prlimit")


def _health(session: zenoh.Session) -> dict[str, Any]:
    for reply in session.get("mpm/mill/monitor/health", timeout=2.0):
        if reply.ok is not None:
            health: dict[str, Any] = json.loads(reply.ok.payload.to_bytes())
            return health
    return {}


def test_a_full_disk_during_the_first_analysis_loses_nothing(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    rows = trajectory_rows("gain-g21")
    unlimited = (resource.RLIM_INFINITY, resource.RLIM_INFINITY)
    with open_session(hub(endpoint)) as session:
        plant = RecordedPlant(session, "mill", rows)
        mon, lines = start_monitor(tmp_path, endpoint)
        try:
            lines.wait(lambda i: i.get("event") == "plant")
            plant.publish(420)
            lines.wait(lambda i: i.get("event") == "skip" and i["to_seq"] == 420)
            resource.prlimit(mon.pid, resource.RLIMIT_FSIZE, (1, resource.RLIM_INFINITY))
            plant.publish(1000)  # the analyses at 540 and 900, the store full
            lines.wait(lambda i: i.get("event") == "verdict" and i["window"]["to_seq"] == 900)
            degraded = lines.wait(lambda i: i.get("event") == "store_degraded")
            assert str(tmp_path / "monitor.sqlite3") in degraded["error"]
            health = _health(session)
            status = subprocess.run(
                [sys.executable, "-m", "monitor.cli", "status", "--connect", endpoint],
                capture_output=True,
                text=True,
                timeout=30,
            )
            resource.prlimit(mon.pid, resource.RLIMIT_FSIZE, unlimited)
            recovered = lines.wait(lambda i: i.get("event") == "store_recovered", timeout=30)
            wait_for(lambda: _health(session).get("store", {}).get("state") == "ok", timeout=10)
            mon.send_signal(signal.SIGTERM)
            mon.wait(15)
        finally:
            reap(mon)
            plant.close()
    store = health["store"]
    print("while degraded:", store)
    assert store["state"] == "degraded" and store["queued_proposals"] == 2  # both findings
    assert store["queued"] >= 3  # the proposal, the verdicts, the resume position
    assert health["analyses_run"] == 2 and health["faults"] == {}  # analyses went on
    assert status.returncode == 0 and "store DEGRADED" in status.stdout, status.stdout
    assert recovered["state"] == "ok" and recovered["written_late"] >= 3
    verdicts = [i for i in lines.items if i.get("event") == "verdict"]
    with Store(tmp_path) as s:
        (proposal,) = s.proposals(all_states=True)
        assert proposal.flagged == ["g21"] and proposal.state == "pending"
        assert proposal.findings == 2 and proposal.window_to_seq == 900
        assert [v["proposal_id"] for v in verdicts] == [proposal.id, proposal.id]
        assert [v["window"]["to_seq"] for v in s.verdicts("mill")] == [540, 900]
        assert [e["window_to_seq"] for e in s.evidence(proposal.id)] == [540, 900]
        resume = s.resume("mill")
        assert resume is not None and resume["last_analysed_seq"] == 900
        assert [d["action"] for d in s.decisions(proposal.id)] == ["filed"]
