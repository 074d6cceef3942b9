"""Each part of the daemon built alone, on a real Zenoh session and a real store.

Ingest, sealing, discovery, results and health are the daemon's parts; each test
builds only the part it tests (and what its constructor asks for), so a part's
behaviour is seen without the daemon's loop around it.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from monitor.analysis import build_analysis
from monitor.config import Config
from monitor.runtime.discovery import Discovery
from monitor.runtime.health import Faults, Health
from monitor.runtime.ingest import Ingest
from monitor.runtime.plant import LivePlant
from monitor.runtime.registry import PlantRegistry
from monitor.runtime.results import Results
from monitor.runtime.scheduler import Decision
from monitor.runtime.sealing import Sealing
from monitor.runtime.sinks import Reporter
from monitor.runtime.workers import Task
from monitor.store.database import Store
from monitor.wire import payload as pl
from monitor.wire.signing import seal
from monitor.wire.transport import keys, open_session
from sim.model import paper_model
from sim.model_messages import model_message_from_matrix
from sim.operating_point import PAPER_OPERATING_POINT as OP
from tests.live_helpers import Collect, RecordedPlant, hub, trajectory_rows
from tests.signing_helpers import local_signer
from tests.zenoh_helpers import free_endpoint, peer, wait_for


class Rows(Collect):
    """A sink keeping the sealed rows' first sequence numbers and counts too."""

    def __init__(self) -> None:
        super().__init__()
        self.spans: list[tuple[int, int]] = []

    def samples(self, plant: str, first_seq: int, rows: np.ndarray, *args: Any) -> None:
        self.spans.append((first_seq, rows.shape[0]))


@pytest.fixture
def bus() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """A router-mode hub and a peer connected to it (the part's session, the plant's)."""
    endpoint = free_endpoint()
    with open_session(hub(endpoint)) as plant_side, open_session(peer(connect=endpoint)) as ours:
        yield ours, plant_side


@pytest.fixture
def small(config: Config) -> Config:
    """One-hour windows after a half-hour warm-up: gain-g21's move at 1 h is analysed
    from 1.5 h on."""
    return replace(config, monitor=replace(config.monitor, window_h=1.0, warmup_h=0.5))


def built(registry: PlantRegistry, plant_id: str = "mill") -> LivePlant:
    plant = registry.get(plant_id)
    assert plant is not None
    plant.build(model_message_from_matrix(paper_model(), OP, plant=plant_id), None, 0)
    plant.replay_pending()
    return plant


def test_ingest_routes_signals_to_the_plant_and_messages_to_the_loop(
    bus: tuple[zenoh.Session, zenoh.Session], config: Config
) -> None:
    ours, plant_side = bus
    registry = PlantRegistry(config.monitor)
    events: queue.Queue[tuple[Any, ...]] = queue.Queue()
    faults = Faults()
    ingest = Ingest("mpm", registry, events, faults)
    declared = ingest.start(ours, "*")
    k = keys("mpm", "mill")
    token = plant_side.liveliness().declare_token(k.alive_controller)
    model = model_message_from_matrix(paper_model(), OP, plant="mill")
    got: list[tuple[Any, ...]] = []

    def drained() -> list[tuple[Any, ...]]:
        while True:
            try:
                got.append(events.get(timeout=0.05))
            except queue.Empty:
                return got

    # Unsigned, the announcement is counted and reported, never taken as the model.
    def refused() -> bool:
        plant_side.put(k.model, pl.encode_model(model))
        return "untrusted" in [e[0] for e in drained()]

    wait_for(refused, what="the unsigned announcement reported")
    assert registry.plants["mill"].early_drops["model_untrusted"] >= 1
    assert not registry.plants["mill"].incoming_models
    signed = seal("model", pl.encode_model(model), local_signer("controller"))

    def seen(kind: str) -> bool:
        plant_side.put(k.model, signed)
        while True:
            try:
                got.append(events.get(timeout=0.05))
            except queue.Empty:
                return any(e[0] == kind for e in got)

    wait_for(lambda: seen("model"), what="the model message on the loop's queue")
    wait_for(lambda: seen("alive"), what="the controller's liveliness on the loop's queue")
    assert ("alive", "mill", True) in got
    plant = registry.plants["mill"]
    assert not plant.ready  # not built: samples wait aside, nothing is dropped
    for n in range(5):
        plant_side.put(k.cv("LOAD"), pl.encode_sample(n, n * 10 / 3600, 0.45))
    plant_side.put(f"{k.root}/bogus/x", b"1")
    wait_for(lambda: len(plant.pending) == 5 and plant.early_drops["unknown_key"] == 1)
    # model puts that came before the controller's token were counted (no_controller),
    # never given a plant; nothing of the served plant was dropped
    unadmitted = ingest.unadmitted.counts
    assert faults.ingest == 0 and unadmitted["not_served"] == unadmitted["registry_full"] == 0
    token.undeclare()
    ingest.stop()
    for obj in declared:
        obj.undeclare()


def test_sealing_reports_every_row_once_and_hands_windows_to_the_worker(
    bus: tuple[zenoh.Session, zenoh.Session], small: Config, tmp_path: Path
) -> None:
    ours, _ = bus
    sink = Rows()
    with Store(tmp_path) as store:
        sealing = Sealing("mpm", store, Reporter(ours, [sink]), build_analysis(small.analysis))
        try:
            plant = built(PlantRegistry(small.monitor))
            data = trajectory_rows("gain-g21")
            # The controller's next model, in force from sample 650 (announced earlier).
            v2 = replace(paper_model(), version=2)
            plant.add_model(model_message_from_matrix(v2, OP, plant="mill", active_from_seq=650))
            for a in range(0, data.shape[0], 100):  # rows arrive while the loop runs
                plant.streams.write_rows(a, data[a : a + 100])
                sealing.advance(plant)
            firsts = [f for f, _ in sink.spans]
            assert firsts == sorted(firsts) and 650 in firsts  # rows cut where v2 begins
            assert sum(n for _, n in sink.spans) == data.shape[0] == plant.streams.sealed + 1
            assert [(v["version"], v["active_from_seq"]) for v in store.model_versions("mill")] == [
                (2, 650)
            ]
            assert [e["version"] for e in sink.events if e["event"] == "model"] == [2]
            assert plant.model is not None and plant.model.version == 2
            assert sealing.running, "no window of gain-g21 was worth analysing"
            wait_for(lambda: sealing.running[0][1].done(), timeout=120, what="the analysis")
            done = list(sealing.finished())
            assert done and done[0][0].plant == "mill"
            detection, _update = done[0][1].result()
            assert detection.detector == small.analysis.detector
        finally:
            sealing.close()
            assert sealing.join(time.monotonic() + 30)


def test_discovery_builds_a_plant_from_its_model_and_history(
    bus: tuple[zenoh.Session, zenoh.Session], config: Config, tmp_path: Path
) -> None:
    ours, plant_side = bus
    data = trajectory_rows("gain-g21")
    recorded = RecordedPlant(plant_side, "mill", data)
    recorded.publish(300)
    sink = Rows()
    registry = PlantRegistry(config.monitor)
    with Store(tmp_path) as store:
        report = Reporter(ours, [sink])
        sealing = Sealing("mpm", store, report, build_analysis(config.analysis))
        discovery = Discovery(ours, "mpm", store, report, sealing)
        try:
            plant = registry.get("mill")
            assert plant is not None
            discovery.discover(plant, refresh=False)
            assert plant.discovering

            def taken_up() -> bool:
                discovery.collect(registry)
                return plant.ready

            wait_for(taken_up, timeout=30, what="the plant built from its history")
            (ev,) = [e for e in sink.events if e["event"] == "plant"]
            assert ev["backfill"] == {"from_seq": 0, "to_seq": 300}
            assert ev["model_version"] == 1 and ev["resume_analysed_seq"] == -1
            assert plant.streams.sealed == 299 and not discovery.found
            rows = plant.streams.rows(0, 300)
            assert np.array_equal(rows, data[:300])
            alive = keys("mpm", "mill").alive_monitor
            wait_for(lambda: any(r.ok is not None for r in plant_side.liveliness().get(alive)))
        finally:
            discovery.close()
            sealing.close()
            assert not discovery.tokens
            assert discovery.join(time.monotonic() + 30)
            assert sealing.join(time.monotonic() + 30)
            recorded.close()


def test_results_store_publish_and_report_a_verdict_and_its_proposal(
    bus: tuple[zenoh.Session, zenoh.Session], config: Config, study: Any, tmp_path: Path
) -> None:
    ours, plant_side = bus
    result = study("gain-g21")
    run = result.runs["mismatch"]
    assert run.detection.flagged and result.update is not None
    model = model_message_from_matrix(paper_model(), OP, plant="mill")
    n = run.window.u.shape[0]
    decision = Decision(to_seq=n, from_seq=0, analyse=True, reason="window", last_move_seq=0)
    task = Task("mill", decision, run.window, model)
    k = keys("mpm", "mill")
    put: list[tuple[str, zenoh.Sample]] = []
    subs = [
        plant_side.declare_subscriber(key, lambda s: put.append((str(s.key_expr), s)))
        for key in (k.verdict, k.proposal)
    ]
    probes = [ours.declare_publisher(key) for key in (k.verdict, k.proposal)]
    wait_for(lambda: all(p.matching_status.matching for p in probes), what="the subscribers")
    sink = Collect()
    registry = PlantRegistry(config.monitor)
    plant = built(registry)
    with Store(tmp_path) as store:
        results = Results(ours, "mpm", store, Reporter(ours, [sink]), approver="erin")
        results.finished(plant, task, run.detection, result.update)
        wait_for(lambda: {key for key, _ in put} == {k.verdict, k.proposal}, what="both puts")
        (verdict,) = sink.verdicts
        assert verdict["flagged"] == run.detection.flagged
        assert verdict["window"]["to_seq"] == n and verdict["model_version"] == 1
        (proposal,) = store.proposals(plant="mill")
        assert verdict["proposal_id"] == proposal.id and proposal.state == "pending"
        assert store.verdicts("mill")[0]["proposal_id"] == proposal.id
        assert store.resume("mill") == {"last_seq": plant.streams.sealed, "last_analysed_seq": n}
        assert plant.analyses == 1 and plant.resume_analysed == n
        published = json.loads(dict(put)[k.verdict].payload.to_bytes())
        assert published == verdict
        assert not any(e["event"] == "approved" for e in sink.events)  # no auto-approval
    for obj in [*subs, *probes]:
        obj.undeclare()


def test_health_answers_for_the_plants_the_query_names(
    bus: tuple[zenoh.Session, zenoh.Session], config: Config
) -> None:
    ours, plant_side = bus
    registry = PlantRegistry(config.monitor)
    for plant_id in ("a", "b"):
        built(registry, plant_id)
    faults = Faults(loop=2, ingest=1)
    health = Health(ours, "mpm", registry, faults)
    queries: queue.Queue[zenoh.Query | None] = queue.Queue()
    q = ours.declare_queryable("mpm/*/monitor/health", queries.put)

    def answer() -> None:  # the daemon's main loop answers the queries its callback queues
        while (query := queries.get()) is not None:
            health.answer(query)

    answering = threading.Thread(target=answer)
    answering.start()
    replies: list[Any] = []

    def answered() -> bool:  # asked again until the queryable has reached the asker
        replies.extend(r.ok for r in plant_side.get("mpm/b/monitor/health", timeout=1.0))
        return any(r is not None for r in replies)

    try:
        wait_for(answered, what="a health reply")
    finally:
        queries.put(None)
        answering.join(10)
    (reply,) = {str(r.key_expr): r for r in replies if r is not None}.values()
    assert str(reply.key_expr) == keys("mpm", "b").health
    body = json.loads(reply.payload.to_bytes())
    assert body["monitor_faults"] == {"loop": 2, "ingest": 1}
    assert body == json.loads(json.dumps(health.of(registry.plants["b"])))
    assert health.due(time.monotonic()) and not health.due(time.monotonic())
    q.undeclare()
