"""The gate checks what the controller will check before it records a decision.

On a real store and a real Zenoh session (a recorded plant standing in for the
controller's subscriber): a 70 KB note is refused by ``mpm approve`` with nothing
approved and the proposal approvable afterwards; an implausible change is refused unless
approved as ``--large``, and the controller (``mpm sim`` as a real process) applies it
only then; a refusal leaves the reason in the audit trail.
"""

from __future__ import annotations

import queue
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import pytest

from monitor.cli.main import main
from monitor.gate import approval as gate
from monitor.store.database import Store, StoreError
from monitor.wire import payload as pl
from monitor.wire.approvals import MAX_NOTE_BYTES, open_bundle
from monitor.wire.transport import keys, open_session
from sim.model import paper_model
from sim.model_messages import approved_from_matrix
from tests.live_helpers import RecordedPlant, hub, trajectory_rows
from tests.signing_helpers import local_trust, opened, signed_bundle
from tests.sim_process import SimProcess
from tests.test_service_store import BASE, file_finding
from tests.test_service_store import keys as gate_keys
from tests.zenoh_helpers import free_endpoint, peer, wait_for

K = keys("mpm", "mill")


def _audit(store: Store, pid: str) -> list[tuple[str, str]]:
    return [(d["action"], d["note"]) for d in store.decisions(pid)]


def test_a_70kb_note_is_refused_before_anything_is_recorded(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with Store(tmp_path) as store:
        store.record_model("mill", 1, 0, paper_model().as_dict())
        p = file_finding(store)
    state = ["--state-dir", str(tmp_path)]
    endpoint = free_endpoint()
    with open_session(hub(endpoint)) as session:
        plant = RecordedPlant(session, "mill", trajectory_rows("gain-g21"))
        try:
            note = "x" * 70_000
            assert main(["approve", p.id, "--note", note, "--connect", endpoint, *state]) == 2
            err = capsys.readouterr().err
            assert "note" in err and f"at most {MAX_NOTE_BYTES}" in err and "pending" in err
            with Store(tmp_path) as store:
                assert store.proposal(p.id).state == "pending"
                refused = [a for a in _audit(store, p.id) if a[0] == "approve_refused"]
                assert len(refused) == 1 and "note" in refused[0][1]
            assert plant.approved == []  # nothing reached the bus
            # ... and the proposal is still approvable, with a note of a sane size.
            assert main(["approve", p.id, "--note", "ok", "--connect", endpoint, *state]) == 0
            wait_for(lambda: len(plant.approved) == 1, what="the approval on the bus")
        finally:
            plant.close()
    verified = open_bundle(plant.approved[0], local_trust())
    assert (verified.approved.proposal_id, verified.approved.note) == (p.id, "ok")


X50 = {"g21": {"k": 7.15e-4 * 50, "a": 1e-6, "th": 0.0, "se": {"k": 1e-5, "a": None, "th": None}}}


def test_an_implausible_change_is_refused_unless_approved_as_large(tmp_path: Path) -> None:
    published: list[bytes] = []
    with Store(tmp_path) as store:
        store.record_model("mill", 1, 0, paper_model().as_dict())
        p = file_finding(store, elements=X50)
        with pytest.raises(StoreError, match="implausible: g21 gain moves by x50"):
            gate.approve(store, p.id, who="erin", **gate_keys(), publish=lambda _, b: None)
        assert store.proposal(p.id).state == "pending"
        assert "implausible" in _audit(store, p.id)[-1][1]
        approved = gate.approve(
            store,
            p.id,
            who="erin",
            **gate_keys(large=True),
            publish=lambda _, b: published.append(b),
        )
        assert approved.state == "approved"
        assert "large change" in _audit(store, p.id)[-1][1]
    (raw,) = published
    verified = open_bundle(raw, local_trust())
    assert verified.large and verified.approved.elements["g21"].k == pytest.approx(7.15e-4 * 50)


def test_the_controller_applies_an_implausible_change_only_when_approved_as_large() -> None:
    endpoint = free_endpoint()
    sim = SimProcess("nominal", "--speed", "max", "--duration-h", "0.1", "--linger",
                     "--listen", endpoint)  # fmt: skip
    try:
        sim.wait_event("ready")
        model = paper_model()
        x50 = model.with_elements({"g21": replace(model["g21"], k=model["g21"].k * 50)})
        approved = approved_from_matrix(
            x50, plant="mill", proposal_id="x50", approver="erin", base_version=1
        )
        events: queue.SimpleQueue[pl.ControllerEvent] = queue.SimpleQueue()
        with open_session(peer(connect=endpoint)) as session:
            sub = session.declare_subscriber(
                K.events,
                lambda s: events.put(pl.decode_event(opened("event", s.payload.to_bytes()))),
            )
            pub = session.declare_publisher(K.approved)
            wait_for(lambda: bool(pub.matching_status.matching), 10.0, "the sim's subscriber")
            pub.put(signed_bundle(approved))
            refused = events.get(timeout=30.0)
            assert (refused.kind, refused.version) == ("refused", 1)
            assert refused.reason.startswith("implausible: g21 gain moves by x50")
            pub.put(signed_bundle(approved, large=True))
            applied = events.get(timeout=30.0)
            assert (applied.kind, applied.version, applied.proposal_id) == ("applied", 2, "x50")
            assert "large" in applied.reason
            sub.undeclare()
    finally:
        sim.kill()


def _sim_answers(bundle_for: Callable[[str], bytes]) -> tuple[str, pl.ControllerEvent]:
    """Start a fresh ``mpm sim`` (no state file), put ``bundle_for(its run id)``: the run
    id and the controller's answer."""
    endpoint = free_endpoint()
    sim = SimProcess("nominal", "--speed", "max", "--duration-h", "0.1", "--linger",
                     "--listen", endpoint)  # fmt: skip
    try:
        sim.wait_event("ready")
        events: queue.SimpleQueue[pl.ControllerEvent] = queue.SimpleQueue()
        with open_session(peer(connect=endpoint)) as session:
            replies = [r.ok for r in session.get(K.model, timeout=10.0) if r.ok is not None]
            current = pl.decode_model(opened("model", replies[0].payload.to_bytes()))
            assert current.version == 1 and current.run_id is not None
            sub = session.declare_subscriber(
                K.events,
                lambda s: events.put(pl.decode_event(opened("event", s.payload.to_bytes()))),
            )
            pub = session.declare_publisher(K.approved)
            wait_for(lambda: bool(pub.matching_status.matching), 10.0, "the sim's subscriber")
            pub.put(bundle_for(current.run_id))
            answer = events.get(timeout=30.0)
            sub.undeclare()
        return current.run_id, answer
    finally:
        sim.kill()


def test_an_approval_applied_by_one_run_is_refused_by_a_fresh_run() -> None:
    """A controller restarted without a state file starts a new run at model version 1:
    an approval of the earlier run, though its base version matches, is refused."""
    model = paper_model()
    approved = approved_from_matrix(
        model.with_elements({"g21": replace(model["g21"], k=model["g21"].k * 1.5)}),
        plant="mill",
        proposal_id="run-bound",
        approver="erin",
        base_version=1,
    )
    made: list[bytes] = []

    def bundle_for(run_id: str) -> bytes:
        if not made:  # made once, against the first run's model
            made.append(signed_bundle(approved, controller_run=run_id))
        return made[0]

    first_run, applied = _sim_answers(bundle_for)
    assert (applied.kind, applied.version) == ("applied", 2), applied
    fresh_run, refused = _sim_answers(bundle_for)
    assert fresh_run != first_run
    assert (refused.kind, refused.version) == ("refused", 1), refused
    assert refused.reason.startswith("replay: proposal made against controller run")


def test_a_proposal_no_monitor_signed_is_shown_and_refused_as_such(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with Store(tmp_path) as store:
        store.record_model("mill", 1, 0, paper_model().as_dict())
        p, _ = store.upsert_proposal(  # filed without the monitor's signature
            plant="mill", base_version=1, flagged=["g21"], window=(0, 540), t_h=1.5,
            elements=X50, base_model=BASE, detection={}, update={},
        )  # fmt: skip
    state = ["--state-dir", str(tmp_path)]
    assert main(["show", p.id, "--no-effect", *state]) == 0
    assert "NOT approvable: no monitor signed this proposal" in capsys.readouterr().out
    assert main(["approve", p.id, "--connect", free_endpoint(), *state]) == 2
    assert "no monitor signed this proposal" in capsys.readouterr().err
    with Store(tmp_path) as store:
        assert store.proposal(p.id).state == "pending"
        assert _audit(store, p.id)[-1] == ("approve_refused", "no monitor signed this proposal")
