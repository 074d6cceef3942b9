"""The monitor's SQLite store and the gate, on a real database file."""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

import pytest

from monitor.gate import approval as gate
from monitor.store.database import SCHEMA_VERSION, Proposal, Store, StoreError, proposal_id
from sim.model import paper_model
from sim.operating_point import PAPER_OPERATING_POINT as OP
from tests.signing_helpers import local_signer, local_trust

BASE = {
    "model": paper_model().as_dict(),
    "operating_point": {
        k: getattr(OP, k).tolist() for k in ("u0", "u_min", "u_max", "y0", "y_min", "y_max")
    },
}
G21 = {"g21": {"k": 0.00107, "a": 1e-6, "th": 0.0, "se": {"k": 1e-5, "a": None, "th": None}}}


def file_finding(store: Store, to_seq: int = 540, version: int = 1, **kw: Any) -> Proposal:
    proposal, _ = store.upsert_proposal(
        plant=kw.get("plant", "mill"),
        base_version=version,
        flagged=kw.get("flagged", ["g21"]),
        window=(0, to_seq),
        t_h=to_seq / 360,
        elements=kw.get("elements", G21),
        base_model=BASE,
        detection={"flagged": ["g21"], "to": to_seq},
        update={"elements": G21},
        run_id=kw.get("run_id", ""),
    )
    gate.seal_proposal(store, proposal, local_signer("monitor"), b"evidence")  # as filed
    return proposal


def keys(**kw: Any) -> dict[str, Any]:
    """The gate's signing key and checks, as ``mpm approve`` passes them."""
    return {
        "signer": local_signer("approval"),
        "trust": local_trust(),
        "max_change_factor": 10.0,
        **kw,
    }


def test_schema_versioned_wal_and_refuses_unknown_version(tmp_path: Path) -> None:
    with Store(tmp_path) as store:
        assert store.conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert store.conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    conn = sqlite3.connect(tmp_path / "monitor.sqlite3")
    conn.execute("PRAGMA user_version=99")
    conn.close()
    with pytest.raises(StoreError, match="schema version 99"):
        Store(tmp_path)


def test_repeated_finding_refreshes_one_proposal_across_reopen(tmp_path: Path) -> None:
    with Store(tmp_path) as store:
        first = file_finding(store, 540)
        again = file_finding(store, 540)  # the same window replayed: nothing new
        assert again.findings == 1
    with Store(tmp_path) as store:  # a restarted daemon
        later = file_finding(store, 900, elements={"g21": {**G21["g21"], "k": 0.00108}})
        assert later.id == first.id == proposal_id("mill", 1, ["g21"])
        assert later.findings == 2 and later.window_to_seq == 900
        assert later.elements["g21"]["k"] == 0.00108
        assert len(store.proposals()) == 1
        assert [e["window_to_seq"] for e in store.evidence(first.id)] == [540, 900]
        other = file_finding(store, 900, flagged=["g23", "g21"])
        assert other.id != first.id and other.flagged == ["g21", "g23"]
        assert len(store.proposals()) == 2


def test_gate_transitions_are_guarded_and_audited(tmp_path: Path) -> None:
    published: list[str] = []
    with Store(tmp_path) as store:
        store.record_model("mill", 1, 0, paper_model().as_dict())
        p = file_finding(store)
        rejected = gate.reject(store, p.id, who="alice", note="looks odd")
        assert rejected.state == "rejected"
        with pytest.raises(StoreError, match="rejected"):
            gate.approve(
                store, p.id, who="bob", **keys(), publish=lambda *a: published.append(a[0].id)
            )
        with pytest.raises(StoreError, match="rejected"):
            gate.reject(store, p.id, who="bob")
        assert published == []
        # a rejected finding stays rejected when it is found again
        assert file_finding(store, 900).state == "rejected"
        q = file_finding(store, 900, flagged=["g23"])
        approved = gate.approve(
            store,
            q.id,
            who="carol",
            note="ok",
            **keys(),
            publish=lambda p, b: published.append(p.id),
        )
        assert approved.state == "approved" and published == [q.id]
        store.record_model("mill", 2, 1000, paper_model().as_dict(), proposal=q.id)
        assert store.proposal(q.id).state == "applied"
        assert store.proposal(q.id).applied_version == 2
        actions = [(d["action"], d["who"]) for d in store.decisions(p.id)]
        assert actions == [
            ("filed", "monitor"),
            ("reject", "alice"),
            ("approve_refused", "bob"),
            ("reject", "bob"),
        ] or actions[:3] == [("filed", "monitor"), ("reject", "alice"), ("approve_refused", "bob")]
        assert [d["action"] for d in store.decisions(q.id)] == ["filed", "approve", "applied"]


def test_stale_proposal_cannot_be_approved(tmp_path: Path) -> None:
    with Store(tmp_path) as store:
        store.record_model("mill", 1, 0, paper_model().as_dict())
        p = file_finding(store)
        other = file_finding(store, flagged=["g23"])
        store.record_model("mill", 2, 2000, paper_model().as_dict())
        assert store.proposal(p.id).state == "stale"  # marked when v2 was seen
        with pytest.raises(StoreError, match="stale"):
            gate.approve(store, p.id, who="dave", **keys(), publish=lambda *a: None)
        with pytest.raises(StoreError, match="stale"):
            gate.approve(store, other.id, who="dave", **keys(), publish=lambda *a: None)
        assert "stale" in [d["action"] for d in store.decisions(p.id)]


def test_approved_message_has_nine_elements_and_predicted_effect(
    tmp_path: Path, config: Any
) -> None:
    from monitor.gate.approval import approved_message

    with Store(tmp_path) as store:
        p = file_finding(store, elements={"g21": {**G21["g21"], "k": 7.15e-4 * 1.5}})
    msg = approved_message(p, "erin", "note")
    assert sorted(msg.elements) == sorted(paper_model().as_dict()["elements"])
    assert msg.elements["g21"].k == pytest.approx(7.15e-4 * 1.5)
    assert msg.elements["g11"].k == paper_model()["g11"].k
    effect = gate.predicted_effect(p, config.controller)
    # with the true g21 as the plant, the current controller is slow, the redesign is fast
    assert effect["redesigned_controller_h"] < 0.5 * effect["current_controller_h"]


def test_gate_commands_publish_only_what_is_approved(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    from monitor.cli.main import main
    from monitor.wire.transport import open_session
    from tests.live_helpers import RecordedPlant, hub, trajectory_rows
    from tests.zenoh_helpers import free_endpoint, wait_for

    with Store(tmp_path) as store:
        store.record_model("mill", 1, 0, paper_model().as_dict())
        first = file_finding(store)
        second = file_finding(store, flagged=["g23"])
    state = ["--state-dir", str(tmp_path)]
    assert main(["proposals", "--json", *state]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert sorted(p["id"] for p in listed) == sorted([first.id, second.id])
    endpoint = free_endpoint()
    with open_session(hub(endpoint)) as session:
        plant = RecordedPlant(session, "mill", trajectory_rows("gain-g21"))
        try:
            assert main(["reject", first.id, "--note", "not now", *state]) == 0
            assert main(["approve", first.id, "--connect", endpoint, *state]) == 2
            assert "rejected" in capsys.readouterr().err
            assert main(["approve", second.id, "--note", "go", "--connect", endpoint, *state]) == 0
            wait_for(lambda: len(plant.approved) == 1, what="the approval on the bus")
            assert main(["approve", second.id, "--connect", endpoint, *state]) == 2
        finally:
            plant.close()
    from monitor.wire.approvals import open_bundle

    msg = open_bundle(plant.approved[0], local_trust()).approved
    assert (msg.proposal_id, msg.base_version, msg.note) == (second.id, 1, "go")
    assert len(plant.approved) == 1  # the rejected and the repeated approval never left
    capsys.readouterr()
    assert main(["show", second.id, "--json", "--no-effect", *state]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["state"] == "approved"
    assert shown["signature"]["trusted"] is True
    assert shown["parameters"]["g21"]["before"]["k"] == paper_model()["g21"].k
    assert [d["action"] for d in shown["audit"]] == ["filed", "approve", "approve_refused"]
    assert main(["show", second.id, "--no-effect", *state]) == 0
    text = capsys.readouterr().out
    assert f"proposal {second.id} for mill: approved" in text and "g21: k 0.000715 ->" in text
    assert "signed by the trusted monitor key" in text
    assert main(["proposals", "--all", *state]) == 0
    assert "rejected" in capsys.readouterr().out
