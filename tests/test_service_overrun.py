"""The daemon's loop falling behind the ring, and a fault in one plant's processing.

The loop is stalled on purpose (rows are written while it does not run, as the Zenoh
callbacks do under flat-out ingest), on a real Zenoh session and store.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from monitor.runtime.daemon import Daemon
from monitor.store.database import Store
from monitor.wire.transport import open_session
from sim.model import paper_model
from sim.model_messages import model_message_from_matrix
from sim.operating_point import PAPER_OPERATING_POINT as OP
from tests.live_helpers import trajectory_rows
from tests.test_service_daemon import Collect
from tests.zenoh_helpers import free_endpoint, peer


class Faulty(Collect):
    """Raises once on the rows of plant ``a``."""

    def __init__(self) -> None:
        super().__init__()
        self.armed = True

    def samples(self, plant: str, *args: Any) -> None:
        if plant == "a" and self.armed:
            self.armed = False
            raise RuntimeError("sink broke")


@pytest.fixture
def daemon(tmp_path: Path, config: Any) -> Iterator[Daemon]:
    small = replace(config, monitor=replace(config.monitor, window_h=0.5, warmup_h=0.5))
    with open_session(peer(listen=free_endpoint())) as session, Store(tmp_path) as store:
        d = Daemon(session, small, store, sinks=[Faulty()])
        try:
            yield d
        finally:
            d.close()
    assert d.join(), "a daemon thread outlived the closed session"


def served(d: Daemon, plant_id: str) -> Any:
    plant = d.registry.get(plant_id)
    assert plant is not None
    plant.build(model_message_from_matrix(paper_model(), OP, plant=plant_id), None, 0)
    plant.replay_pending()
    return plant


def rows(n: int) -> np.ndarray:
    base = trajectory_rows("gain-g21")
    return np.vstack([base] * (n // base.shape[0] + 1))[:n]


def test_a_stalled_loop_skips_ahead_restarts_the_warm_up_and_stays_up(daemon: Daemon) -> None:
    plant = served(daemon, "mill")
    decisions: list[Any] = []
    decided = daemon.sealing.decided
    daemon.sealing.decided = lambda p, dec, w: (decisions.append(dec), decided(p, dec, w))  # type: ignore[method-assign]
    cap = plant.streams.capacity
    data = rows(4 * cap)
    plant.streams.write_rows(0, data[: 3 * cap])  # the loop did not run meanwhile
    daemon.step()
    h = plant.health()
    assert h["overruns"] == 1 and h["faults"] == {}
    first = h["rows_skipped"]
    assert first >= 2 * cap  # at least what the ring no longer held
    assert h["dropped"]["overrun"] == first * data.shape[1]
    assert plant.schedule.processed == plant.streams.sealed == 3 * cap - 1
    assert plant.schedule.anchor.trusted_from >= first + plant.schedule.warmup_n
    assert any(e["event"] == "overrun" for e in daemon.sinks[0].events)
    # Nothing is analysed before the restarted warm-up; afterwards the loop goes on.
    assert all(not d.analyse for d in decisions)
    for a in range(3 * cap, 4 * cap, cap // 2):  # a loop that keeps up again
        plant.streams.write_rows(a, data[a : a + cap // 2])
        daemon.step()
    assert plant.health()["overruns"] == 1
    assert plant.schedule.processed == plant.streams.sealed == 4 * cap - 1
    later = [d for d in decisions if d.to_seq > 3 * cap]
    assert later and all(d.to_seq > plant.schedule.anchor.trusted_from for d in later)


def test_a_fault_in_one_plant_restarts_its_window_and_spares_the_others(daemon: Daemon) -> None:
    daemon.sinks[0].armed = False
    a, b = served(daemon, "a"), served(daemon, "b")
    data = rows(1200)
    for p in (a, b):
        p.streams.write_rows(0, data[:600])
    daemon.sinks[0].armed = True
    daemon.step()  # the sink raises on plant a's rows
    assert a.health()["faults"] == {"advance": 1} and "sink broke" in a.last_fault
    assert a.schedule.anchor.seq == a.streams.sealed + 1  # its window restarts
    assert b.health()["faults"] == {} and b.schedule.processed == b.streams.sealed == 599
    assert any(e["event"] == "plant_fault" for e in daemon.sinks[0].events)
    for p in (a, b):
        p.streams.write_rows(600, data[600:])
    daemon.step()
    assert a.schedule.processed == b.schedule.processed == 1199
    assert a.health()["faults"] == {"advance": 1}
