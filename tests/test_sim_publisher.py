"""``mpm sim`` as a real process on loopback Zenoh (multicast off): streams, model,
history, approvals and shutdown, checked against the offline closed loop."""

from __future__ import annotations

import json
import math
import queue
from collections import defaultdict
from typing import Any

import msgspec
import numpy as np
import pytest
import zenoh

from monitor.config import Config
from monitor.wire import payload as pl
from monitor.wire.transport import keys, open_session, parse_signal_key
from sim.live import LiveLoop
from sim.model import Element, paper_model
from sim.model_messages import approved_from_matrix, message_matrix
from sim.scenario import load_scenario
from tests.signing_helpers import opened, signed_bundle
from tests.sim_process import SimProcess, offline_run
from tests.zenoh_helpers import free_endpoint, peer, wait_for

T = paper_model().sample_time_h
K = keys("mpm", "mill")
SIGNALS = [("cv", n) for n in ("PSE", "LOAD", "SLEV")] + [("mv", n) for n in ("CFF", "MFS", "SFW")]
SIGNALS += [("sp", n) for n in ("PSE", "LOAD", "SLEV")]


class Collector:
    """Every signal sample received, per key, decoded in the test's own thread."""

    def __init__(self) -> None:
        self.raw: queue.SimpleQueue[tuple[str, bytes, bool]] = queue.SimpleQueue()
        self.by_key: dict[tuple[str, str], list[pl.Sample]] = defaultdict(list)
        self.stamped = True

    def callback(self, sample: zenoh.Sample) -> None:
        self.raw.put(
            (str(sample.key_expr), sample.payload.to_bytes(), sample.timestamp is not None)
        )

    def drain(self) -> int:
        while True:
            try:
                key, payload, stamped = self.raw.get_nowait()
            except queue.Empty:
                return sum(len(v) for v in self.by_key.values())
            parsed = parse_signal_key(key)
            if parsed is None:
                continue
            self.stamped &= stamped
            self.by_key[parsed[1:]].append(pl.decode_sample(payload, parsed[2]))

    def wait_count(self, count: int, timeout: float = 30.0) -> None:
        wait_for(lambda: self.drain() >= count, timeout, f"{count} samples")

    def values(self, kind: str, name: str) -> np.ndarray:
        return np.array([s.value for s in self.by_key[(kind, name)]])


def _get_one(session: zenoh.Session, selector: str) -> bytes:
    replies = [r for r in session.get(selector, timeout=5.0)]
    assert len(replies) == 1 and replies[0].ok is not None, selector
    return replies[0].ok.payload.to_bytes()


def test_stream_model_and_history_match_the_offline_closed_loop(config: Config) -> None:
    endpoint = free_endpoint()
    n = 400
    seed = 5
    sim = SimProcess(
        "gain-g21", "--speed", "max", "--duration-h", str(n * T), "--seed", str(seed),
        "--listen", endpoint, "--wait-for-subscribers", "--linger",
    )  # fmt: skip
    try:
        ready = sim.wait_event("ready")
        assert (ready["plant"], ready["model_version"]) == ("mill", 1)
        got = Collector()
        with open_session(peer(connect=endpoint)) as session:
            sub = session.declare_subscriber(f"{K.root}/*/*", got.callback)
            got.wait_count(9 * n)
            assert sim.wait_event("done")["samples"] == n
            offline, _ = offline_run("gain-g21", config, n, seed)
            for kind, name in SIGNALS:
                samples = got.by_key[(kind, name)]
                assert [s.seq for s in samples] == list(range(n)), (kind, name)
                assert [s.t_h for s in samples] == offline.t_h.tolist()
            assert got.stamped
            for j, name in enumerate(("CFF", "MFS", "SFW")):
                assert np.max(np.abs(got.values("mv", name) - offline.u[:, j])) <= 1e-12
            for i, name in enumerate(("PSE", "LOAD", "SLEV")):
                assert np.max(np.abs(got.values("cv", name) - offline.y[:, i])) <= 1e-12
                assert np.array_equal(got.values("sp", name), offline.r[:, i])
            assert np.ptp(offline.u[:, 0]) > 1.0  # the LOAD step moved the MVs

            model = pl.decode_model(opened("model", _get_one(session, K.model)))  # a late get
            assert (model.version, model.active_from_seq, model.plant) == (1, 0, "mill")
            assert message_matrix(model).elements == paper_model().elements

            hist = pl.decode_history(
                opened("history", _get_one(session, f"{K.history}?from_seq=50;to_seq=260"))
            )
            assert (hist.seq_from, hist.seq_to) == (50, 260)
            assert hist.mv["CFF"] == got.values("mv", "CFF")[50:260].tolist()
            assert hist.cv["LOAD"] == got.values("cv", "LOAD")[50:260].tolist()
            assert hist.sp["LOAD"] == got.values("sp", "LOAD")[50:260].tolist()
            assert [m.version for m in hist.model_versions] == [1]
            whole = pl.decode_history(opened("history", _get_one(session, K.history)))
            assert (whole.seq_from, whole.seq_to) == (0, n)
            sub.undeclare()
        code, stopped = sim.terminate()
        assert code == 0 and stopped["shutdown_s"] < 2.0
        assert stopped["samples"] == n
    finally:
        sim.kill()


def _approval(base: Any, **changes: Element) -> pl.ApprovedModel:
    model = paper_model().with_elements(changes) if changes else paper_model()
    return approved_from_matrix(
        model, plant="mill", proposal_id=base, approver="tester", base_version=1
    )


def _edited(msg: pl.ApprovedModel, name: str, **params: float) -> bytes:
    """A signed bundle of ``msg`` with ``name`` edited (stdlib json writes NaN, as a
    broken monitor would)."""
    return signed_bundle(msg, edit={name: params})


def test_approvals_are_checked_and_applied_at_a_sample_boundary(config: Config) -> None:
    endpoint = free_endpoint()
    seed = 9
    sim = SimProcess(
        "gain-g21", "--speed", "300", "--seed", str(seed), "--listen", endpoint,
        "--wait-for-subscribers",
    )  # fmt: skip
    try:
        sim.wait_event("ready")
        got = Collector()
        events: queue.SimpleQueue[pl.ControllerEvent] = queue.SimpleQueue()
        models: queue.SimpleQueue[pl.ModelMessage] = queue.SimpleQueue()
        with open_session(peer(connect=endpoint)) as session:
            subs = [
                session.declare_subscriber(f"{K.root}/*/*", got.callback),
                session.declare_subscriber(
                    K.events,
                    lambda s: events.put(pl.decode_event(opened("event", s.payload.to_bytes()))),
                ),
                session.declare_subscriber(
                    K.model,
                    lambda s: models.put(pl.decode_model(opened("model", s.payload.to_bytes()))),
                ),
            ]
            pub = session.declare_publisher(K.approved)
            wait_for(lambda: bool(pub.matching_status.matching), 10.0, "the sim's subscriber")
            got.wait_count(9 * 20)  # the plant is running: approvals land mid-stream
            true_g21 = load_scenario("gain-g21").plant_model(paper_model())["g21"]
            good = _approval("good", g21=true_g21)
            g21 = good.elements["g21"]
            bad: list[tuple[bytes, str]] = [
                (_edited(good, "g21", k=math.nan), "malformed"),
                (_edited(good, "g21", k=-g21.k), "gain_sign"),
                (_edited(good, "g11", a=-0.5), "unstable"),
                (_edited(good, "g12", th=-0.02), "negative_delay"),
                (signed_bundle(msgspec.structs.replace(good, base_version=7)), "stale"),
                (signed_bundle(msgspec.structs.replace(good, plant="other")), "wrong_plant"),
                (pl.encode_approved(good), "signature"),  # unsigned: anyone could put it
                (b"[" * 60000, "signature"),  # hostile nesting, just under the size cap
                (b"{not json", "signature"),
            ]
            for payload, code in bad:
                pub.put(payload)
                event = events.get(timeout=10.0)
                assert (event.kind, event.version) == ("refused", 1), event
                assert event.reason.startswith(code + ":"), event
            assert event.proposal_id is None  # the unparsable one carries no id
            pub.put(signed_bundle(good))
            applied = events.get(timeout=10.0)
            assert (applied.kind, applied.version, applied.proposal_id) == ("applied", 2, "good")
            model = models.get(timeout=10.0)
            assert (model.version, model.active_from_seq) == (2, applied.seq)
            assert model.proposal_id == "good" and model.approver == "tester"
            assert message_matrix(model)["g21"] == true_g21
            assert applied.t_h == applied.seq * T

            pub.put(signed_bundle(good))  # the same proposal again: a replay
            again = events.get(timeout=10.0)
            assert (again.kind, again.version) == ("refused", 2)
            assert again.reason.startswith("replay:")

            switch = applied.seq
            assert switch >= 20
            got.wait_count(9 * (switch + 30))
            for s in subs:
                s.undeclare()
        code, stopped = sim.terminate()
        assert code == 0 and stopped["shutdown_s"] < 2.0
    finally:
        sim.kill()
    # The same run in-process, redesigned at the same sample: the stream matches it.
    loop = LiveLoop(load_scenario("gain-g21"), config.controller, seed=seed)
    rows = [loop.step() for _ in range(switch)]
    loop.apply(good)
    rows += [loop.step() for _ in range(30)]
    u = np.array([r[2] for r in rows])
    for j, name in enumerate(("CFF", "MFS", "SFW")):
        assert np.max(np.abs(got.values("mv", name)[: switch + 30] - u[:, j])) <= 1e-9
    # ... and differs from the run that kept the old model (the redesign did something).
    keep = LiveLoop(load_scenario("gain-g21"), config.controller, seed=seed)
    u_keep = np.array([keep.step()[2] for _ in range(switch + 30)])
    assert np.array_equal(u_keep[:switch], u[:switch])
    assert np.max(np.abs(u_keep[switch:] - u[switch:])) > 1e-6


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_paced_sim_stops_on_a_signal_within_two_seconds(sig: str) -> None:
    import signal

    sim = SimProcess("nominal", "--speed", "1")  # real time: one sample per 10 s
    try:
        sim.wait_event("ready")
        code, stopped = sim.stop(getattr(signal, sig))
        assert code == 0 and stopped["shutdown_s"] < 2.0
        assert stopped["reason"] == sig
    finally:
        sim.kill()


def test_a_killed_sim_resumes_from_its_state_file(config: Config, tmp_path: Any) -> None:
    """SIGKILL mid-run, restart: the run continues where it was, redesign included."""
    state = tmp_path / "sim-state.json"
    seed = 4
    args = ("gain-g21", "--speed", "600", "--seed", str(seed), "--state-file", str(state))
    first_ep, second_ep = free_endpoint(), free_endpoint()
    sim = SimProcess(*args, "--listen", first_ep, "--wait-for-subscribers")
    try:
        assert sim.wait_event("ready")["resumed"] is False
        got = Collector()
        events: queue.SimpleQueue[pl.ControllerEvent] = queue.SimpleQueue()
        with open_session(peer(connect=first_ep)) as session:
            subs = [
                session.declare_subscriber(f"{K.root}/*/*", got.callback),
                session.declare_subscriber(
                    K.events,
                    lambda s: events.put(pl.decode_event(opened("event", s.payload.to_bytes()))),
                ),
            ]
            pub = session.declare_publisher(K.approved)
            wait_for(lambda: bool(pub.matching_status.matching), 10.0, "the sim's subscriber")
            got.wait_count(9 * 30)
            true_g21 = load_scenario("gain-g21").plant_model(paper_model())["g21"]
            good = _approval("resume", g21=true_g21)
            pub.put(signed_bundle(good))
            applied = events.get(timeout=10.0)
            assert applied.kind == "applied"

            def saved_beyond_switch() -> bool:
                doc = json.loads(state.read_text()) if state.exists() else {}
                return bool(doc.get("approvals")) and doc["next_seq"] > applied.seq + 20

            wait_for(saved_beyond_switch, 15.0, "a state save after the redesign")
            sim.proc.kill()  # SIGKILL: no chance to save anything more
            sim.proc.wait(timeout=5)
            for s in subs:
                s.undeclare()
        got.drain()
        before = {k: list(v) for k, v in got.by_key.items()}
    finally:
        sim.kill()

    sim = SimProcess(*args, "--listen", second_ep, "--wait-for-subscribers")
    try:
        ready = sim.wait_event("ready")
        resumed_at = ready["next_seq"]
        assert ready["resumed"] is True and ready["model_version"] == 2
        # Samples still in flight at the kill may be lost; the history has them.
        assert resumed_at > applied.seq + 20
        got = Collector()
        with open_session(peer(connect=second_ep)) as session:
            sub = session.declare_subscriber(f"{K.root}/*/*", got.callback)
            model = pl.decode_model(opened("model", _get_one(session, K.model)))
            assert (model.version, model.active_from_seq) == (2, applied.seq)
            # The approval applied before the kill, put again: the restarted run knows it.
            replayed: queue.SimpleQueue[pl.ControllerEvent] = queue.SimpleQueue()
            ev = session.declare_subscriber(
                K.events,
                lambda s: replayed.put(pl.decode_event(opened("event", s.payload.to_bytes()))),
            )
            pub = session.declare_publisher(K.approved)
            wait_for(lambda: bool(pub.matching_status.matching), 10.0, "the sim's subscriber")
            pub.put(signed_bundle(good))
            again = replayed.get(timeout=10.0)
            assert (again.kind, again.version, again.proposal_id) == ("refused", 2, "resume")
            assert again.reason.startswith("replay:")
            ev.undeclare()

            def far_enough() -> bool:
                got.drain()
                seqs = [s.seq for s in got.by_key[("mv", "CFF")]]
                return bool(seqs) and max(seqs) >= resumed_at + 40

            wait_for(far_enough, 20.0, "40 samples after the restart")
            hist = pl.decode_history(
                opened("history", _get_one(session, f"{K.history}?from_seq=0;to_seq={resumed_at}"))
            )
            sub.undeclare()
        code, stopped = sim.terminate()
        assert code == 0 and stopped["shutdown_s"] < 2.0
    finally:
        sim.kill()
    # The replayed record is what the first process published ...
    first_cff = [s.value for s in before[("mv", "CFF")] if s.seq < resumed_at]
    assert hist.mv["CFF"][: len(first_cff)] == first_cff
    # ... and the resumed stream is the undisturbed run with the same redesign.
    loop = LiveLoop(load_scenario("gain-g21"), config.controller, seed=seed)
    rows = [loop.step() for _ in range(applied.seq)]
    loop.apply(good)
    rows += [loop.step() for _ in range(resumed_at + 40 - applied.seq)]
    after = {s.seq: s.value for s in got.by_key[("mv", "CFF")]}
    seqs = [n for n in range(resumed_at, resumed_at + 40)]
    assert all(n in after for n in seqs)
    assert max(abs(after[n] - rows[n][2][0]) for n in seqs) <= 1e-9


def test_stream_through_a_router_session() -> None:
    """Sim and subscriber both connect to a router-mode session (zenohd's stand-in)."""
    from monitor.wire.transport import ZenohSettings

    endpoint = free_endpoint()
    n = 120
    with open_session(ZenohSettings(mode="router", listen=(endpoint,))):
        sim = SimProcess(
            "nominal", "--speed", "max", "--duration-h", str(n * T), "--connect", endpoint,
            "--wait-for-subscribers", "--plant", "mill2",
        )  # fmt: skip
        try:
            sim.wait_event("ready")
            got = Collector()
            client = ZenohSettings(mode="client", connect=(endpoint,))
            with open_session(client) as session:
                sub = session.declare_subscriber("mpm/mill2/*/*", got.callback)
                got.wait_count(9 * n)
                sub.undeclare()
            assert sim.wait_event("stopped")["samples"] == n
            assert sim.proc.wait(timeout=5) == 0
        finally:
            sim.kill()
    assert got.stamped
    for kind, name in SIGNALS:
        assert [s.seq for s in got.by_key[(kind, name)]] == list(range(n))
