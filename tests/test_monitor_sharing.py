"""Three ``mpm monitor --member`` processes share eight plants; one is SIGKILLed mid-run.

Each plant is served by exactly one monitor (the rendezvous-hash owner); when its
owner dies the survivors take its plants over, rebuilds their windows from the plant's
history queryable and reaches the right verdicts; each mismatched plant gets exactly
one proposal (ids derive from the finding, and both monitors share one store).
"""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest

from monitor.runtime.membership import assignment
from monitor.store.database import Store
from monitor.wire.transport import open_session
from tests.live_helpers import RecordedPlant, hub, trajectory_rows
from tests.secure_zenoh import MpmProcess
from tests.zenoh_helpers import free_endpoint

PLANTS = {f"p{i}": ("gain-g21", "nominal")[i % 2] for i in range(8)}
TRUTH = {"gain-g21": {"g21"}, "nominal": set()}
MEMBERS = ("monitor-1", "monitor-2", "monitor-3")
SPLIT = 540  # samples published before the kill (1.5 h: after the 1 h LOAD step)
END = 1260  # samples published in all (3.5 h)


class Monitor(MpmProcess):
    def __init__(self, stack: ExitStack, endpoint: str, member: str, state: Path) -> None:
        self.member = member
        # client mode: liveliness tokens of peers that reach each other only through a
        # router are not forwarded between them (zenoh 1.x), so members would not meet
        config = state.parent / f"{member}.toml"
        config.write_text(f'[zenoh]\nmode = "client"\nconnect = ["{endpoint}"]\n')
        argv = ["monitor", "--config", str(config), "--state-dir", str(state)]
        argv += ["--member", member, "--group", "test"]
        super().__init__(stack, *argv)

    def drain(self) -> list[dict[str, Any]]:
        return self.lines.matching()

    def seen_events(self) -> list[dict[str, Any]]:
        return self.drain()

    def served(self) -> set[str]:
        """The plants this monitor serves now: built ("plant") and not since "released"."""
        now: set[str] = set()
        for e in self.drain():
            if e["event"] == "plant":
                now.add(e["plant"])
            elif e["event"] == "released":
                now.discard(e["plant"])
        return now

    def wait_served(self, plants: set[str], timeout: float) -> None:
        """Until this monitor serves exactly ``plants``."""
        end = time.monotonic() + timeout
        while self.served() != plants:
            assert time.monotonic() < end, (
                f"{self.member} serves {self.served()}, not {plants}: "
                f"{[e for e in self.seen_events() if e['event'] != 'verdict'][-12:]}"
            )
            time.sleep(0.02)


@pytest.fixture()
def bus() -> Iterator[tuple[str, Any]]:
    endpoint = free_endpoint()
    with open_session(hub(endpoint)) as session:
        yield endpoint, session


@pytest.mark.slow
def test_three_monitors_share_eight_plants_and_take_over(
    bus: tuple[str, Any], tmp_path: Path
) -> None:
    endpoint, session = bus
    rows = {p: trajectory_rows(s) for p, s in PLANTS.items()}
    owners = assignment(PLANTS, MEMBERS)
    assert set(owners.values()) == set(MEMBERS), "the test needs both monitors to own plants"
    state = tmp_path / "state"
    with ExitStack() as stack:
        mons = {m: Monitor(stack, endpoint, m, state) for m in MEMBERS}
        for mon in mons.values():
            mon.lines.wait("ready")
        end = time.monotonic() + 10.0
        while len(list(session.liveliness().get("mpm/@monitors/test/*", timeout=2.0))) < 3:
            assert time.monotonic() < end, "the monitors never saw each other"
        plants = {p: RecordedPlant(session, p, r) for p, r in rows.items()}
        for plant in plants.values():
            plant.publish(SPLIT)
        # exactly one monitor serves each plant: its rendezvous owner
        for m, mon in mons.items():
            mon.wait_served({p for p, o in owners.items() if o == m}, 60.0)
        victim = mons[owners["p0"]]
        survivors = [mon for m, mon in mons.items() if m != victim.member]
        lost = {p for p, o in owners.items() if o == victim.member}
        after = assignment(PLANTS, [mon.member for mon in survivors])
        before_kill = {mon.member: len(mon.drain()) for mon in survivors}
        killed = time.monotonic()
        victim.p.send_signal(signal.SIGKILL)
        victim.p.wait(10)
        # the survivors hear of it through liveliness and rebuild the plants on their next
        # samples from the history queryable
        for plant in plants.values():
            plant.publish(SPLIT + 6)
        for mon in survivors:
            mon.wait_served({p for p, o in after.items() if o == mon.member}, 10.0)
        takeover_s = time.monotonic() - killed
        rebuilt = [
            e
            for mon in survivors
            for e in mon.drain()[before_kill[mon.member] :]
            if e["event"] == "plant"
        ]
        # the new owners rebuilt the windows from the plants' history
        assert sorted(e["plant"] for e in rebuilt) == sorted(lost)
        assert all(e["backfill"]["to_seq"] >= SPLIT for e in rebuilt), rebuilt
        print(f"takeover of {sorted(lost)} after SIGKILL: {takeover_s:.2f} s")
        assert takeover_s < 10.0
        for plant in plants.values():
            plant.publish(END)
        end = time.monotonic() + 90.0
        while True:
            verdicts = [e for mon in survivors for e in mon.drain() if e["event"] == "verdict"]
            last = {
                p: max((v["window"]["to_seq"] for v in verdicts if v["plant"] == p), default=0)
                for p in PLANTS
            }
            if all(last[p] > SPLIT for p in PLANTS):  # each analysed after the takeover
                break
            assert time.monotonic() < end, f"analyses did not reach the end: {last}"
            time.sleep(0.05)
    # every verdict came from the plant's owner at the time
    assert {e["plant"] for e in victim.drain() if e["event"] == "verdict"} <= lost
    for mon in survivors:
        events = mon.drain()
        first, then = events[: before_kill[mon.member]], events[before_kill[mon.member] :]
        mine = {p for p, o in owners.items() if o == mon.member}
        assert {e["plant"] for e in first if e["event"] == "verdict"} <= mine
        mine_after = {p for p, o in after.items() if o == mon.member}
        assert {e["plant"] for e in then if e["event"] == "verdict"} <= mine_after
    everything = [e for mon in mons.values() for e in mon.drain()]
    for v in (e for e in everything if e["event"] == "verdict"):
        truth = TRUTH[PLANTS[v["plant"]]]
        assert set(v["flagged"]) <= truth, v
    with Store(state) as store:
        proposals = store.proposals(all_states=True)
    assert sorted(p.plant for p in proposals) == [p for p, s in PLANTS.items() if s == "gain-g21"]
    published = {(e["plant"], e["id"]) for e in everything if e["event"] == "proposal"}
    assert sorted(published) == sorted((p.plant, p.id) for p in proposals)
