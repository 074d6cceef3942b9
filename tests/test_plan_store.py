"""Plans in the real SQLite store, through the gate and the CLI (``mpm`` as a process).

A plan signed with the run's monitor key is filed; ``mpm plans`` and ``mpm show`` read it
back; ``mpm approve`` signs and puts it on the bus, where a real ``mpm sim`` admits it;
a rejected plan cannot be approved; a row edited after signing is not approvable; a
schema-2 store is migrated to schema 3 keeping its rows.
"""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from monitor.gate.plans import approve_plan
from monitor.plans.signing import open_plan_bundle, sign_plan
from monitor.store.database import SCHEMA_VERSION, Store
from monitor.store.opening import StoreError
from monitor.store.plans import decide_plan, file_plan, plan_decisions, stored_plan, stored_plans
from monitor.store.schema import PLAN_TABLES, SCHEMA
from tests.plan_helpers import step_plan
from tests.signing_helpers import local_signer, local_trust
from tests.sim_process import SimProcess
from tests.zenoh_helpers import free_endpoint


def mpm(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "monitor.cli", *args],
        capture_output=True, text=True, timeout=120, env=env,
    )  # fmt: skip


def _filed(tmp: Path, plan_id: str = "mill-v1-plan-store", version: int = 1) -> None:
    plan = step_plan(version=version, plan_id=plan_id)
    with Store(tmp) as store:
        file_plan(store, plan, sign_plan(local_signer("monitor"), plan))
        file_plan(store, plan, sign_plan(local_signer("monitor"), plan))  # a replay: no-op
        assert [d["action"] for d in plan_decisions(store, plan_id)] == ["filed"]


def test_plans_are_listed_shown_rejected_and_not_approvable_once_rejected(tmp_path: Path) -> None:
    _filed(tmp_path)
    listed = mpm("plans", "--json", "--state-dir", str(tmp_path))
    assert listed.returncode == 0, listed.stderr
    rows = json.loads(listed.stdout)
    assert [(r["plan_id"], r["state"]) for r in rows] == [("mill-v1-plan-store", "pending")]
    shown = mpm("show", "mill-v1-plan-store", "--state-dir", str(tmp_path))
    assert shown.returncode == 0, shown.stderr
    assert "| 0.00 | LOAD | 0.42 |" in shown.stdout and "pending" in shown.stdout
    rejected = mpm(
        "reject", "mill-v1-plan-store", "--note", "not today", "--state-dir", str(tmp_path)
    )
    assert rejected.returncode == 0, rejected.stderr
    again = mpm("approve", "mill-v1-plan-store", "--state-dir", str(tmp_path), "--timeout", "1")
    assert again.returncode != 0 and "rejected" in again.stderr
    with Store(tmp_path) as store:
        assert stored_plan(store, "mill-v1-plan-store").state == "rejected"
        assert [d["action"] for d in plan_decisions(store, "mill-v1-plan-store")] == [
            "filed",
            "rejected",
        ]


def test_an_edited_row_is_not_approvable_and_a_genuine_one_verifies(tmp_path: Path) -> None:
    _filed(tmp_path)
    signer, trust = local_signer("approval"), local_trust()
    sent: list[bytes] = []
    with Store(tmp_path) as store:
        edited = json.loads(store.conn.execute("SELECT plan FROM plans").fetchone()[0])
        edited["steps"][0]["value"] = 0.31
        with store.transaction() as c:
            c.execute("UPDATE plans SET plan = ?", (json.dumps(edited),))
        with pytest.raises(StoreError, match="differs from its signed bytes"):
            approve_plan(store, "mill-v1-plan-store", signer=signer, trust=trust, who="jdoe",
                         publish=sent.append)  # fmt: skip
        assert sent == [] and stored_plan(store, "mill-v1-plan-store").state == "pending"
    _filed(tmp_path, "mill-v1-plan-good")
    with Store(tmp_path) as store:
        done = approve_plan(store, "mill-v1-plan-good", signer=signer, trust=trust, who="jdoe",
                            publish=sent.append)  # fmt: skip
        assert done.state == "approved"
        with pytest.raises(StoreError, match="cannot become approved"):
            decide_plan(store, "mill-v1-plan-good", "approved", who="x")
    verified = open_plan_bundle(sent[0], trust)
    assert verified.plan.plan_id == "mill-v1-plan-good" and verified.approver == "jdoe"


def test_mpm_approve_puts_the_plan_and_the_controller_admits_it(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    sim = SimProcess("nominal", "--speed", "300", "--duration-h", "4", "--listen", endpoint)
    try:
        version = int(sim.wait_event("ready")["model_version"])
        _filed(tmp_path, "mill-plan-cli", version)
        out = mpm("approve", "mill-plan-cli", "--state-dir", str(tmp_path), "--connect", endpoint)
        assert out.returncode == 0, out.stderr
        admitted = sim.wait_event("plan_admitted")
        assert admitted["plan_id"] == "mill-plan-cli"
        cancel = mpm("cancel", "mill-plan-cli", "--state-dir", str(tmp_path), "--connect", endpoint)
        assert cancel.returncode == 0, cancel.stderr
        assert sim.wait_event("plan_cancelled")["plan_id"] == "mill-plan-cli"
    finally:
        sim.kill()
    with Store(tmp_path, readonly=True) as store:
        assert stored_plan(store, "mill-plan-cli").state == "cancelled"


def test_a_schema_2_store_gains_the_plan_tables_and_keeps_its_rows(tmp_path: Path) -> None:
    plan_tables = {s.strip() for s in PLAN_TABLES.split(";") if s.strip()}
    old = [s for s in SCHEMA.split(";") if s.strip() and s.strip() not in plan_tables]
    conn = sqlite3.connect(tmp_path / "monitor.sqlite3")
    conn.executescript(";".join(old) + ";")
    conn.execute(
        "INSERT INTO resume (plant, last_seq, last_analysed_seq, updated_at, run_id) "
        "VALUES ('mill', 900, 900, 0, 'r1')"
    )
    conn.execute("PRAGMA user_version=2")
    conn.commit()
    conn.close()
    with Store(tmp_path, readonly=True) as store:  # read as it is: no plans yet
        assert stored_plans(store) == []
    with Store(tmp_path) as store:
        assert store.conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 3
        assert store.resume("mill", "r1") == {"last_seq": 900, "last_analysed_seq": 900}
        plan = step_plan()
        file_plan(store, plan, sign_plan(local_signer("monitor"), plan))
        assert [p.plan.plan_id for p in stored_plans(store)] == [plan.plan_id]
