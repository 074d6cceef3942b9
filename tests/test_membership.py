"""Monitors share plants by liveliness membership and rendezvous hashing; a killed one's
plants are taken over by the others, and only those move."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from monitor.runtime.membership import Membership, assignment, moved, owner
from tests.secure_zenoh import ZENOH_DIR, client_config, free_port, router, router_copy, sessions

PLANTS = [f"plant-{i}" for i in range(8)]


def test_assignment_properties() -> None:
    plants = [f"p{i}" for i in range(3000)]
    members = ["monitor-1", "monitor-2", "monitor-3"]
    full = assignment(plants, members)
    assert set(full.values()) == set(members)
    assert full == assignment(plants, reversed(members))  # no order dependence
    counts = [list(full.values()).count(m) for m in members]
    assert all(abs(c - 1000) < 150 for c in counts), counts  # about 1/n each
    without = assignment(plants, members[:2])
    # a member leaving moves only its own plants
    assert moved(full, without) == {p for p, m in full.items() if m == "monitor-3"}
    # a member joining takes plants only for itself
    joined = assignment(plants, [*members, "monitor-4"])
    assert {joined[p] for p in moved(full, joined)} == {"monitor-4"}
    assert owner("p1", []) is None


_MEMBER = textwrap.dedent(
    """
    import sys, threading, zenoh
    from monitor.runtime.membership import Membership
    cfg = zenoh.Config.from_json5(sys.argv[1])
    with zenoh.open(cfg) as session, Membership(session, sys.argv[2]):
        print("ready", flush=True)
        sys.stdin.read()
    """
)


@pytest.fixture()
def dev_router(tmp_path: Path) -> Iterator[str]:
    port = free_port()
    path = router_copy(
        ZENOH_DIR / "dev-router.json5", tmp_path / "dev.json5", tmp_path, tmp_path, port, "viewer"
    )
    with router(path):
        yield f"tcp/127.0.0.1:{port}"


def _partition(members: list[Membership]) -> bool:
    owned = [m.mine(PLANTS) for m in members]
    return sum(len(o) for o in owned) == len(PLANTS) and set().union(*owned) == set(PLANTS)


def test_killed_monitor_plants_are_taken_over(dev_router: str) -> None:
    peer = {"mode": "client", "connect": {"endpoints": [dev_router]}}
    peer["scouting"] = {"multicast": {"enabled": False}}
    with (
        sessions(client_config(dev_router), client_config(dev_router)) as (s1, s2),
        Membership(s1, "monitor-1") as m1,
        Membership(s2, "monitor-2") as m2,
    ):
        proc = subprocess.Popen(
            [sys.executable, "-c", _MEMBER, json.dumps(peer), "monitor-3"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
            three = {"monitor-1", "monitor-2", "monitor-3"}
            for m in (m1, m2):
                assert m.wait_for(lambda ms: ms == three, 10.0), m.members
            # every plant served by exactly one of the three
            before = assignment(PLANTS, three)
            assert m1.mine(PLANTS) | m2.mine(PLANTS) == {
                p for p, o in before.items() if o != "monitor-3"
            }
            assert not m1.mine(PLANTS) & m2.mine(PLANTS)
            lost = {p for p, o in before.items() if o == "monitor-3"}
            killed_at = time.monotonic()
            proc.send_signal(signal.SIGKILL)
            two = {"monitor-1", "monitor-2"}
            for m in (m1, m2):
                assert m.wait_for(lambda ms: ms == two, 10.0), m.members
            takeover_s = time.monotonic() - killed_at
            assert _partition([m1, m2])
            after = assignment(PLANTS, two)
            assert moved(before, after) == lost  # only the dead member's plants moved
            print(f"takeover of {len(lost)} plants after SIGKILL: {takeover_s:.3f} s")
            assert takeover_s < 10.0
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.communicate()
