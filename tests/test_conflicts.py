"""Samples raced ahead of the plant: two values for one seq are a conflict, seen and kept
off every analysis (``mpm monitor`` as a real process, the attacker a third process).

The attack: another process puts seqs ``head+1 .. head+355`` on all nine keys with the
last values frozen, before the plant gets there. The monitor cannot tell which of two
values is the plant's; it keeps the first, counts every genuine sample that differs as
a ``conflict`` (none is dropped silently), reports it at once, analyses no window
holding one, and withdraws what it had published from such rows before the genuine
samples showed the conflict.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from monitor.review.recorder import rolling_path
from monitor.store.database import Store
from monitor.wire.transport import open_session
from tests.live_helpers import RecordedPlant, hub, reap, start_monitor, trajectory_rows
from tests.test_review_daemon import _rows as _recorded
from tests.test_secure_site import site  # noqa: F401  (the secured site fixture)
from tests.zenoh_helpers import free_endpoint, wait_for

RACE = r"""
import json, sys, time, zenoh
from monitor.wire import payload as pl
from monitor.runtime.streams import signal_names
from monitor.wire.transport import ZenohSettings, open_session
from sim.model import CV_NAMES, MV_NAMES
SIGNALS = signal_names(MV_NAMES, CV_NAMES)
endpoint, first, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
frozen = json.loads(sys.argv[4])
T = 10.0 / 3600.0
with open_session(ZenohSettings(connect=(endpoint,))) as s:
    pubs = [s.declare_publisher(f"mpm/mill/{sig}", congestion_control=zenoh.CongestionControl.BLOCK)
            for sig in SIGNALS]
    end = time.monotonic() + 20
    while not all(p.matching_status.matching for p in pubs):  # else the first puts are lost
        assert time.monotonic() < end, "the monitor never matched"
        time.sleep(0.01)
    for seq in range(first, first + n):
        for pub, v in zip(pubs, frozen):
            pub.put(pl.encode_sample(seq, seq * T, v))
    print(json.dumps({"sent": n * len(pubs)}), flush=True)
"""

HEAD = 600  # the plant's last seq before the race (after the first analysis, at 540)
RACED = 355
CHECK_N = 60  # one check interval (10 plant-minutes of 10 s samples)


def _health(session: zenoh.Session) -> dict[str, Any] | None:
    for reply in session.get("mpm/mill/monitor/health", timeout=2.0):
        if reply.ok is not None:
            health: dict[str, Any] = json.loads(reply.ok.payload.to_bytes())
            return health
    return None


def _overlaps(v: dict[str, Any], a: int, b: int) -> bool:
    return bool(v["window"]["from_seq"] <= b and a < v["window"]["to_seq"])


def test_raced_seqs_are_conflicts_reported_and_never_analysed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("RERUN", raising=False)  # the monitor's recording is read back
    endpoint = free_endpoint()
    rows = trajectory_rows("gain-g21")
    first, last = HEAD + 1, HEAD + RACED
    frozen = rows[HEAD].tolist()
    with open_session(hub(endpoint)) as session:
        plant = RecordedPlant(session, "mill", rows)
        proc, lines = start_monitor(tmp_path, endpoint, "--rrd", str(tmp_path / "live.rrd"))
        try:
            lines.wait(lambda i: i.get("event") == "plant")
            plant.publish(HEAD + 1)
            lines.wait(lambda i: i.get("event") == "verdict" and i["window"]["to_seq"] == 540)
            race = subprocess.run(
                [sys.executable, "-c", RACE, endpoint, str(first), str(RACED), json.dumps(frozen)],
                capture_output=True,
                text=True,
                timeout=120,
            )
            assert json.loads(race.stdout)["sent"] == RACED * 9, race.stderr
            wait_for(
                lambda: (_health(session) or {}).get("head_seq") == last,
                timeout=30,
                what="the raced samples in the monitor's ring",
            )
            # the genuine samples reach the raced seqs: one check interval of them
            plant.publish(first + CHECK_N)
            conflict = lines.wait(lambda i: i.get("event") == "conflict", timeout=30)
            reported_at = len(lines.items)
            assert first <= conflict["first_seq"] <= conflict["last_seq"] < first + CHECK_N
            plant.publish(len(rows))
            wait_for(
                lambda: (_health(session) or {}).get("sealed_seq", 0) >= len(rows) - 7,
                timeout=60,
                what="every genuine sample sealed",
            )
            health = _health(session)
            assert health is not None
            proc.send_signal(signal.SIGTERM)  # the recording is closed on the way out
            proc.wait(30)
        finally:
            reap(proc)
            plant.close()
    texts = [
        cell[0]
        for _, cell in _recorded(
            rolling_path(tmp_path / "live.rrd", "mill", 0), "/plants/mill/events", "TextLog:text"
        )
    ]
    assert any(t.startswith("error: conflict: count") for t in texts), texts[-5:]
    genuine = rows[first : last + 1]
    differ = int((genuine != np.asarray(frozen)).sum())
    same = genuine.size - differ
    print("conflicts", differ, "true duplicates", same, "health", health["dropped"])
    # every genuine sample of the raced seqs is accounted for, none silently discarded
    assert health["conflicts"] == differ and health["dropped"]["conflict"] == differ
    assert health["dropped"]["duplicate"] == same
    assert health["faults"]["conflict"] >= 1 and "conflict" in health["last_fault"]
    assert health["gaps"] == 0  # the raced rows were whole: a race, not a gap
    events = [i for i in lines.items if i.get("event") == "conflict"]
    assert sum(e["count"] for e in events) == differ
    assert min(e["first_seq"] for e in events) == first
    assert max(e["last_seq"] for e in events) == last
    # no analysis decided after the conflict was reported holds a raced row ...
    later = [i for i in lines.items[reported_at:] if i.get("event") == "verdict"]
    assert not [v for v in later if _overlaps(v, first, last)]
    # ... and what was published from raced rows before the plant got there is withdrawn
    withdrawn = {w["to_seq"] for e in events for w in e["withdrawn"]}
    with Store(tmp_path) as store:
        stored = store.verdicts("mill")
        status = {
            v["window"]["to_seq"]: r["status"]
            for v, r in zip(
                stored,
                store.conn.execute(
                    "SELECT status FROM verdicts WHERE plant = 'mill' "
                    "ORDER BY model_version, window_to_seq"
                ),
                strict=True,
            )
        }
        proposals = store.proposals(all_states=True)
    for v in stored:
        if _overlaps(v, first, last):
            assert status[v["window"]["to_seq"]] == "withdrawn"
            assert v["window"]["to_seq"] in withdrawn
        else:
            assert status[v["window"]["to_seq"]] == "analysed"
    assert status[540] == "analysed"  # before the race: stands
    skips = [i["reason"] for i in lines.items[reported_at:] if i.get("event") == "skip"]
    assert any("conflicting samples" in r for r in skips)  # the reason is said
    for p in proposals:  # nothing standing rests on raced rows
        if p.state == "pending":
            assert not (p.window_from_seq <= last and first < p.window_to_seq)


def test_a_conflict_keeps_the_first_value_and_is_handed_on_once() -> None:
    from monitor.runtime.streams import PlantStreams
    from tests.live_helpers import SIGNALS, T

    s = PlantStreams(SIGNALS, 100, T, reorder=3, max_ahead=20)
    s.start(0)
    for seq in range(5):
        for sig in SIGNALS:
            s.offer(sig, seq, seq * T, 1.0)
    s.seal()
    assert s.offer("cv/LOAD", 2, 2 * T, 1.0) == "duplicate"
    assert s.offer("cv/LOAD", 2, 2 * T, 9.0) == "conflict"  # sealed row
    s.offer("mv/CFF", 6, 6 * T, 1.0)
    assert s.offer("mv/CFF", 6, 6 * T, 3.0) == "conflict"  # row not sealed yet
    assert s.rows(2, 3)[0, 4] == 1.0 and s.rows(6, 7)[0, 0] == 1.0  # the first stays
    taken = s.take_conflicts()
    assert taken is not None and (taken.count, taken.first_seq, taken.last_seq) == (2, 2, 6)
    assert taken.last_mv_seq == 6 and taken.signals == {"cv/LOAD", "mv/CFF"}
    assert s.take_conflicts() is None
    assert list(s.conflict_log) == [(2, "cv/LOAD", 1.0, 9.0), (6, "mv/CFF", 1.0, 3.0)]


def test_no_window_holds_a_conflict_and_the_reason_says_so(config: Any) -> None:
    from dataclasses import replace

    from monitor.runtime.scheduler import ModelInForce, PlantSchedule
    from monitor.runtime.streams import PlantStreams
    from sim.model import paper_model
    from sim.operating_point import PAPER_OPERATING_POINT as OP
    from tests.live_helpers import SIGNALS, T

    settings = replace(config.monitor, warmup_h=1.0)
    sch = PlantSchedule(settings, T, 3)
    sch.set_model(ModelInForce(paper_model(), 0, OP.u0, OP.y0))
    sch.start(0)
    rows = np.tile(np.concatenate([OP.u0, OP.y0, OP.y0]), (1200, 1))
    rows[600:, 7] = 0.50  # a LOAD move after the conflict
    s = PlantStreams(SIGNALS, sch.ring_rows + 400, T)
    s.start(0)
    s.write_rows(0, rows)
    s.seal()
    sch.mark_conflict(500, -1)  # a CV conflict: the state is untouched
    assert sch.anchor is not None and sch.anchor.trusted_from == 0
    out = sch.feed(0, s.rows(0, 1200), s)
    analysed = [d for d, _ in out if d.analyse]
    assert analysed and all(d.from_seq > 500 for d in analysed)
    reasons = {d.to_seq: d.reason for d, _ in out}
    assert reasons[540].startswith("conflicting samples up to seq 500 are never analysed")
    sch.mark_conflict(1100, 1100)  # an MV conflict: the state carried over it is in doubt
    assert sch.anchor.trusted_from == 1101 + 360
    assert sch.span_start(1200)[0] >= 1101


def test_published_analyses_on_conflicting_rows_are_withdrawn(tmp_path: Path) -> None:
    from monitor.config import MonitorSettings
    from monitor.runtime.plant import LivePlant
    from monitor.runtime.streams import PlantStreams
    from tests.live_helpers import SIGNALS, T
    from tests.test_service_store import file_finding

    plant = LivePlant("mill", MonitorSettings())
    plant.streams = PlantStreams(SIGNALS, 100, T, reorder=3, max_ahead=20)
    plant.streams.start(0)
    with Store(tmp_path) as store:
        p = file_finding(store, to_seq=40)
        store.record_verdict(
            "mill",
            {"model_version": 1, "window": {"from_seq": 0, "to_seq": 40}, "t_h": 0.1}
            | {"status": "analysed", "flagged": ["g21"]},
        )
        plant.published.extend([(0, 10, 1, None), (0, 40, 1, p.id)])
        for seq in range(30):
            plant.streams.offer("cv/PSE", seq, seq * T, 0.8)
        plant.streams.offer("cv/PSE", 20, 20 * T, 0.9)
        event = plant.take_conflicts()
        assert event is not None and event["first_seq"] == event["last_seq"] == 20
        assert event["withdrawn"] == [
            {"from_seq": 0, "to_seq": 40, "model_version": 1, "proposal_id": p.id}
        ]
        assert plant.poisoned(15, 25) and not plant.poisoned(21, 40)
        store.withdraw("mill", 1, 40, p.id, "window holds conflicting samples at seq 20..20")
        assert store.proposal(p.id).state == "withdrawn"
        status = store.conn.execute("SELECT status FROM verdicts").fetchone()[0]
        assert status == "withdrawn"
        again = file_finding(store, to_seq=900)  # found again on clean rows: refiled
        assert again.state == "pending" and again.window_to_seq == 900
        actions = [d["action"] for d in store.decisions(p.id)]
        assert actions == ["filed", "withdrawn", "refiled"]


def test_on_the_secured_site_another_identity_cannot_race_a_plant(
    site: dict[str, Any],  # noqa: F811  (the fixture imported above)
) -> None:
    """The same race from the monitor's and the viewer's identities through the site
    router: their puts on the plant's keys are refused, the monitor sees no conflict."""
    from monitor.wire import payload as pl
    from tests.secure_zenoh import MpmProcess, client_config, sessions
    from tests.test_secure_site import COMPOSE

    files, stack = site["files"], site["stack"]
    monitor = MpmProcess(
        stack, "monitor", "--config", str(files["monitor.toml"]), "--state-dir", str(site["state"])
    )
    monitor.lines.wait("ready")
    sim = MpmProcess(
        stack,
        "sim",
        *("gain-g21", "--plant", "mill", "--speed", "3000", "--duration-h", "2", "--linger"),
        *("--wait-for-subscribers", "--config", str(files["sim.toml"])),
    )
    sim.lines.wait("ready")
    monitor.lines.wait("plant")
    creds = dict(x.split(":", 1) for x in (COMPOSE / "credentials.txt").read_text().split())
    T = 10.0 / 3600.0
    configs = [
        client_config(site["endpoint"], site["certs"], name, name, creds[name])
        for name in ("monitor-2", "viewer")
    ]
    with sessions(*configs) as forgers:
        wait_for(lambda: _health(forgers[1]) is not None, timeout=30, what="health")
        head = int((_health(forgers[1]) or {})["head_seq"])
        for forger in forgers:
            for seq in range(head + 1, head + 1 + RACED):
                for sig in ("mv/CFF", "mv/MFS", "mv/SFW", "cv/PSE", "cv/LOAD", "cv/SLEV"):
                    forger.put(f"mpm/mill/{sig}", pl.encode_sample(seq, seq * T, 1.0))
        proposal = monitor.lines.wait("proposal", timeout=60.0)
        wait_for(
            lambda: (_health(forgers[1]) or {}).get("sealed_seq", 0) >= 700,
            timeout=60,
            what="the plant's 2 h sealed",
        )
        health = _health(forgers[1])
    assert health is not None
    print("secured site, after the race:", health["dropped"], "conflicts", health["conflicts"])
    assert proposal["flagged"] == ["g21"]
    assert health["conflicts"] == 0 and health["dropped_total"] == 0 and health["gaps"] == 0
    assert not [e for e in monitor.lines.matching() if e.get("event") == "conflict"]
