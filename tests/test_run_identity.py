"""Run identity: every controller run has an id (announced with its model), the store
keys analyses, resume points and proposals by it, a new run starts fresh.

Real ``mpm sim`` / ``mpm monitor`` / gate processes on a local bus of their own, on the
default state dir (``XDG_DATA_HOME`` pointed into the test's directory).
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any

from monitor.demo.json_lines import JsonLines
from monitor.store.database import Store
from monitor.store.schema import SCHEMA, SCHEMA_VERSION
from tests.local_machine import PROPOSAL_BOUND_S, Machine
from tests.test_service_store import file_finding
from tests.zenoh_helpers import wait_for

START_S = 30.0


def proposals(machine: Machine) -> list[dict[str, Any]]:
    done = machine.run("proposals", "--all", "--json")
    assert done.returncode == 0, done.stderr
    rows: list[dict[str, Any]] = json.loads(done.stdout)
    return rows


def run_once(machine: Machine) -> tuple[str, dict[str, Any]]:
    """A fresh sim and monitor until the sim's run has a pending g21 proposal."""
    sim = machine.start("sim", "gain-g21", "--speed", "300", "--hold-at-h", "2", output=True)
    assert sim.stdout is not None
    run_id = str(JsonLines(sim.stdout).wait("ready", timeout=START_S)["run_id"])
    machine.start("monitor")
    mine: list[dict[str, Any]] = []

    def filed() -> bool:
        mine[:] = [p for p in proposals(machine) if p["run_id"] == run_id]
        return any(p["state"] == "pending" and p["flagged"] == ["g21"] for p in mine)

    wait_for(filed, timeout=PROPOSAL_BOUND_S, what=f"a pending g21 proposal of run {run_id}")
    return run_id, mine[0]


def stop_everything(machine: Machine) -> None:
    machine.close()
    machine.procs.clear()


def test_a_second_run_gets_its_own_pending_proposal(tmp_path: Path) -> None:
    machine = Machine(tmp_path)
    machine.env["XDG_DATA_HOME"] = str(tmp_path / "data")
    try:
        first_run, first = run_once(machine)
        approved = machine.run("approve", first["id"], "--confirm", "--timeout", "20")
        assert approved.returncode == 0, approved.stderr
        stop_everything(machine)
        second_run, second = run_once(machine)
    finally:
        machine.close()
    assert second_run != first_run and second["id"] != first["id"]
    rows = {p["run_id"]: p for p in proposals(machine)}
    assert rows[first_run]["state"] == "applied" and rows[second_run]["state"] == "pending"
    listing = machine.run("proposals", "--all").stdout
    assert f"run {first_run}" in listing and f"run {second_run}" in listing
    shown = machine.run("show", second["id"], "--no-effect").stdout
    assert f"of run {second_run}" in shown.splitlines()[0]


def test_a_resumed_sim_keeps_its_run_id(tmp_path: Path) -> None:
    machine = Machine(tmp_path)
    state = str(tmp_path / "sim-state.json")
    ids = []
    try:
        for _ in range(2):
            sim = machine.start("sim", "nominal", "--state-file", state, output=True)
            assert sim.stdout is not None
            ids.append(JsonLines(sim.stdout).wait("ready", timeout=START_S)["run_id"])
            sim.terminate()
            sim.wait(15)
        fresh = machine.start("sim", "nominal", output=True)
        assert fresh.stdout is not None
        other = JsonLines(fresh.stdout).wait("ready", timeout=START_S)["run_id"]
    finally:
        machine.close()
    assert ids[0] == ids[1] and other != ids[0]


V1_RESUME = """CREATE TABLE resume (
    plant TEXT PRIMARY KEY,
    last_seq INTEGER NOT NULL,
    last_analysed_seq INTEGER NOT NULL,
    updated_at REAL NOT NULL
)"""


def _version_1_schema() -> str:
    """This version's tables as version 1 had them: no run id anywhere."""
    statements = [stmt.strip() for stmt in SCHEMA.split(";") if stmt.strip()]
    old = [
        V1_RESUME
        if stmt.startswith("CREATE TABLE resume")
        else stmt.replace("    run_id TEXT NOT NULL DEFAULT '',\n", "").replace(
            "plant, run_id, ", "plant, "
        )
        for stmt in statements
    ]
    return ";\n".join(old) + ";"


def test_a_version_1_store_is_migrated_keeping_its_rows(tmp_path: Path) -> None:
    conn = sqlite3.connect(tmp_path / "monitor.sqlite3")
    conn.executescript(_version_1_schema())
    conn.execute(
        "INSERT INTO resume (plant, last_seq, last_analysed_seq, updated_at) "
        "VALUES ('mill', 900, 900, 0)"
    )
    conn.execute(
        "INSERT INTO proposals (id, plant, base_version, flagged, state, created_at, "
        "updated_at, window_from_seq, window_to_seq, t_h, elements, base_model) "
        "VALUES ('pold', 'mill', 1, 'g21', 'applied', 0, 0, 0, 540, 1.5, '{}', '{}')"
    )
    conn.execute(
        "INSERT INTO decisions (proposal_id, action, who, at) VALUES ('pold', 'filed', 'm', 0)"
    )
    conn.execute("PRAGMA user_version=1")
    conn.commit()
    conn.close()
    assert SCHEMA_VERSION == 3
    with Store(tmp_path) as store:
        assert store.conn.execute("PRAGMA user_version").fetchone()[0] == 3
        old = store.proposal("pold")
        assert (old.run_id, old.state) == ("", "applied")
        assert [d["action"] for d in store.decisions("pold")] == ["filed"]
        assert store.resume("mill") == {"last_seq": 900, "last_analysed_seq": 900}
        assert store.resume("mill", "r2") is None  # a new run starts fresh
        new = file_finding(store, run_id="r2")
        assert new.id != old.id and new.state == "pending" and new.run_id == "r2"
        assert store.conn.execute("PRAGMA foreign_keys").fetchone()[0] == 1
