"""The daemon's Rerun recording: a real daemon on loopback Zenoh, a recorded gain-g21
plant, the Rerun sink writing rolling files, read back with Rerun's reader."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rerun.chunk import RrdReader

from monitor.review.daemon_sink import RerunSink
from monitor.review.recorder import rolling_path
from monitor.review.sinks import SinkOptions
from monitor.runtime.daemon import Daemon
from monitor.store.database import Store
from monitor.wire.transport import open_session
from tests.live_helpers import Collect, RecordedPlant, hub, trajectory_rows
from tests.zenoh_helpers import free_endpoint, peer, wait_for


def _rows(path: Path, entity: str, component: str) -> list[tuple[dict[str, Any], Any]]:
    """Every row of ``entity`` (index values, the component's cell), chunk by chunk."""
    out = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            d = chunk.to_record_batch().to_pydict()
            if component not in d:
                continue
            for i, cell in enumerate(d[component]):
                if cell is not None:
                    out.append(({k: d[k][i] for k in d if ":" not in k}, cell))
    return out


@pytest.fixture(scope="module")
def live_recording(tmp_path_factory, config):
    tmp = tmp_path_factory.mktemp("live")
    endpoint = free_endpoint()
    rrd = tmp / "live.rrd"
    with pytest.MonkeyPatch.context() as mp, open_session(hub(endpoint)) as bus:
        mp.setenv("RERUN", "on")
        plant = RecordedPlant(bus, "mill", trajectory_rows("gain-g21"))
        session = open_session(peer(connect=endpoint))
        store = Store(tmp / "state")
        collect = Collect()
        review = RerunSink(SinkOptions(rrd=rrd), config.controller, roll_hours=24.0)
        daemon = Daemon(session, config, store, sinks=[collect, review], auto_approve=True)
        review.attach(daemon)
        stop = threading.Event()
        thread = threading.Thread(target=daemon.run, args=(stop,))
        try:
            daemon.start()
            thread.start()
            wait_for(lambda: "mill" in daemon.plants and daemon.plants["mill"].ready)
            plant.publish(1800)
            wait_for(lambda: len(collect.verdicts) >= 4, timeout=90, what="four verdicts")
            wait_for(
                lambda: any(e.get("event") == "approved" for e in collect.events),
                timeout=30,
                what="the auto-approval",
            )
        finally:
            stop.set()
            thread.join(10)
            daemon.close()
            review.close()
            store.close()
            session.close()
            plant.close()
            assert daemon.join(), "a daemon thread outlived the closed session"
    return rolling_path(rrd, "mill", 0), collect


def test_plant_signals_on_plant_and_wall_time(live_recording):
    path, _ = live_recording
    rows = _rows(path, "/plants/mill/cv/LOAD", "Scalars:scalars")
    assert len(rows) == 1800
    t_h = np.array([idx["plant_time"].total_seconds() / 3600 for idx, _ in rows])
    sp = np.array([cell[1] for _, cell in rows])
    assert np.allclose(sp[t_h < 1 - 1e-9], 45.0) and np.allclose(sp[t_h >= 1 - 1e-9], 50.0)
    assert all(idx["wall_time"] is not None and idx["seq"] is not None for idx, _ in rows)
    seqs = sorted(idx["seq"] for idx, _ in rows)
    assert seqs == list(range(1800))


def test_each_analysis_flags_g21_in_the_grid_and_logs_residuals(live_recording):
    path, collect = live_recording
    trend = _rows(path, "/plants/mill/quality_trend/g21", "Scalars:scalars")
    assert len(trend) == len(collect.verdicts) >= 4
    for _, (score, bound, threshold) in trend:
        assert score > bound and score > threshold
    for el in ("g11", "g22", "g33"):
        for _, (score, bound, threshold) in _rows(
            path, f"/plants/mill/quality_trend/{el}", "Scalars:scalars"
        ):
            assert not (score > bound and score > threshold), el
    res = _rows(path, "/plants/mill/residual", "Scalars:scalars")
    times = [idx["plant_time"] for idx, _ in res]
    assert len(times) == len(set(times)) > 1000  # overlapping windows drawn once


def test_detection_proposal_and_approval_are_events_with_their_documents(live_recording):
    path, _ = live_recording
    texts = [cell[0] for _, cell in _rows(path, "/plants/mill/events", "TextLog:text")]
    assert any(t.startswith("detection: sensitivity flags g21") for t in texts), texts
    assert any(t.startswith("proposal: new proposal") for t in texts), texts
    assert any(t.startswith("approval: proposal") for t in texts), texts
    docs = [
        cell[0] for _, cell in _rows(path, "/plants/mill/documents/proposal", "TextDocument:text")
    ]
    assert any("APPROVED" in d for d in docs) and any("PROPOSED" in d for d in docs)
    steps = {
        name: _rows(path, f"/plants/mill/{name}/step/cv/LOAD", "Scalars:scalars")
        for name in ("before", "after")
    }
    assert all(len(v) == 3600 for v in steps.values())  # one 10 h test each, new proposal

    def settling(rows: list) -> float:
        t = np.array([idx["plant_time"].total_seconds() / 3600 for idx, _ in rows])
        load = np.array([cell[0] for _, cell in rows])
        outside = np.flatnonzero(np.abs(load - 50.0) > 0.1)
        return float(t[outside[-1] + 1] - t[0] - 1.0)

    # the proposed model as the plant: the old controller is slow, the redesign is not
    assert settling(steps["before"]) > 5 * settling(steps["after"])
