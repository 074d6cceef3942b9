"""The monitor daemon over real Zenoh sessions on loopback, with a recorded plant."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from monitor.runtime.daemon import Daemon
from monitor.store.database import Store
from monitor.wire.transport import open_session
from tests.live_helpers import Collect, RecordedPlant, hub, trajectory_rows
from tests.zenoh_helpers import free_endpoint, peer, wait_for


class Running:
    def __init__(self, endpoint: str, state_dir: Path, config: Any) -> None:
        self.session = open_session(peer(connect=endpoint))
        self.store = Store(state_dir)
        self.sink = Collect()
        self.daemon = Daemon(self.session, config, self.store, sinks=[self.sink])
        self.daemon.start()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.daemon.run, args=(self.stop,))
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)
        self.daemon.close()
        self.store.close()
        self.session.close()
        assert self.daemon.join(), "a daemon thread outlived the closed session"


@pytest.fixture
def bus() -> Iterator[tuple[str, Any]]:
    endpoint = free_endpoint()
    with open_session(hub(endpoint)) as session:
        yield endpoint, session


def check_verdict(v: dict[str, Any], truth: set[str]) -> None:
    """Names no wrong element and claims no ok it could not have seen."""
    assert v["status"] == "analysed", v
    assert set(v["flagged"]) <= truth, v["flagged"]
    for name, e in v["elements"].items():
        if e["verdict"] == "ok":
            assert e["bound"] is not None and e["bound"] <= e["threshold"], (name, e)
        if name not in truth:
            assert e["verdict"] != "mismatch", (name, e)


def test_gain_g21_stream_and_late_join_give_the_same_verdicts(
    bus: tuple[str, Any], tmp_path: Path, config: Any
) -> None:
    endpoint, session = bus
    rows = trajectory_rows("gain-g21")
    plant = RecordedPlant(session, "mill", rows)
    early = Running(endpoint, tmp_path / "a", config)
    late = None
    try:
        wait_for(lambda: "mill" in early.daemon.plants and early.daemon.plants["mill"].ready)
        plant.publish(470)  # 1.3 h: mid-transient after the 1 h LOAD move
        wait_for(lambda: early.daemon.plants["mill"].streams.sealed >= 460, what="early ingest")
        late = Running(endpoint, tmp_path / "b", config)
        wait_for(lambda: "mill" in late.daemon.plants and late.daemon.plants["mill"].ready)
        plant.publish(len(rows))
        for run in (early, late):
            wait_for(lambda r=run: len(r.sink.verdicts) >= 4, timeout=60, what="four verdicts")
        a, b = early.sink.verdicts, late.sink.verdicts
        assert [v["window"]["to_seq"] for v in a] == [540, 900, 1260, 1620]
        assert [v["window"] for v in a] == [v["window"] for v in b]
        for va, vb in zip(a, b, strict=True):
            check_verdict(va, {"g21"})
            assert va["flagged"] == vb["flagged"] == ["g21"]
            for n in va["elements"]:
                assert va["elements"][n]["verdict"] == vb["elements"][n]["verdict"]
                assert va["elements"][n]["score"] == pytest.approx(
                    vb["elements"][n]["score"], rel=1e-6, abs=1e-9
                )
        # one proposal, refreshed by each later finding
        props = early.store.proposals()
        assert len(props) == 1 and props[0].flagged == ["g21"] and props[0].findings == 4
        health = early.daemon.plants["mill"].health()
        assert health["dropped_total"] == 0 and health["gaps"] == 0
        assert health["analyses_run"] == 4
    finally:
        early.close()
        if late is not None:
            late.close()
        plant.close()


def test_one_monitor_serves_four_plants_without_mixing(
    bus: tuple[str, Any], tmp_path: Path, config: Any
) -> None:
    endpoint, session = bus
    truth = {
        "a": ("gain-g21", {"g21"}),
        "b": ("nominal", set()),
        "c": ("tau-g21-g23", {"g21", "g23"}),
        "d": ("g11-multi", {"g11"}),
    }
    plants = {
        pid: RecordedPlant(session, pid, trajectory_rows(sc)) for pid, (sc, _) in truth.items()
    }
    mon = Running(endpoint, tmp_path, config)
    try:
        wait_for(lambda: all(p in mon.daemon.plants and mon.daemon.plants[p].ready for p in truth))
        for plant in plants.values():
            plant.publish(1800)
        wait_for(lambda: len(mon.sink.verdicts) >= 16, timeout=90, what="16 verdicts")
        for pid, (_, expected) in truth.items():
            mine = [v for v in mon.sink.verdicts if v["plant"] == pid]
            assert [v["window"]["to_seq"] for v in mine] == [540, 900, 1260, 1620]
            for v in mine:  # never a wrong element, never another plant's finding
                check_verdict(v, expected)
            assert set(mine[-1]["flagged"]) == expected, (pid, mine[-1]["flagged"])
            assert [p.flagged for p in mon.store.proposals(plant=pid)] == (
                [sorted(expected)] if expected else []
            )
    finally:
        mon.close()
        for plant in plants.values():
            plant.close()
