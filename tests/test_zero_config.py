"""Zero configuration on one machine: no endpoint flag anywhere, any start order.

Each test runs on its own local bus (``MPM_ZENOH_LOCAL_PORT`` set to a free port in
the children's environment), so parallel test runs on the machine never meet; the
processes are given no ``--connect``/``--listen`` and no config file. The waits are
bounded (the issue's 60 s for a proposal), never timed assertions.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from monitor.wire.local_bus import LOCAL_PORT_ENV
from monitor.wire.transport import ZenohSettings, open_session, zenoh_config
from tests.local_machine import Machine, free_port
from tests.zenoh_helpers import wait_for


@pytest.fixture
def machine(tmp_path: Path) -> Iterator[Machine]:
    m = Machine(tmp_path)
    try:
        yield m
    finally:
        m.close()


def test_sim_then_monitor_meet_with_no_endpoint(machine: Machine) -> None:
    machine.sim()
    time.sleep(1.0)  # the simulator holds the well-known port before the monitor starts
    machine.monitor()
    (p,) = machine.wait_for_g21({"mill"})
    assert p["state"] == "pending" and p["base_version"] == 1


def test_monitor_then_sim_meet_with_no_endpoint(machine: Machine) -> None:
    machine.monitor()
    time.sleep(1.0)  # now the monitor holds the port
    machine.sim()
    (p,) = machine.wait_for_g21({"mill"})
    assert p["state"] == "pending"


def test_three_simulators_one_monitor_and_status(machine: Machine) -> None:
    plants = {"mill", "mill2", "mill3"}
    first, *others = sorted(plants)
    machine.sim(first)
    machine.monitor()
    for plant in others:
        machine.sim(plant)
    rows = machine.wait_for_g21(plants)
    assert sorted(p["plant"] for p in rows) == sorted(plants)
    status = machine.run("status", "--json")
    assert status.returncode == 0, status.stderr
    assert {h["plant"] for h in json.loads(status.stdout)} == plants


def test_the_bus_outlives_the_process_holding_the_port(monkeypatch: pytest.MonkeyPatch) -> None:
    """Gossip links the peers directly: the port's holder leaving splits nobody, and a
    peer started afterwards (which takes the port over, or connects) reaches the others."""
    monkeypatch.setenv(LOCAL_PORT_ENV, str(free_port()))
    got: list[str] = []
    holder = open_session(ZenohSettings())
    with open_session(ZenohSettings()) as listener, open_session(ZenohSettings()) as talker:
        sub = listener.declare_subscriber("zc/**", lambda s: got.append(s.payload.to_string()))
        wait_for(lambda: (talker.put("zc/a", "before"), "before" in got)[1], what="first put")
        holder.close()
        time.sleep(0.5)
        wait_for(lambda: (talker.put("zc/a", "after"), "after" in got)[1], what="after holder left")
        with open_session(ZenohSettings()) as late:
            wait_for(lambda: (late.put("zc/b", "late"), "late" in got)[1], what="late peer")
        sub.undeclare()


def test_local_bus_listens_on_loopback_only_and_yields_to_endpoints() -> None:
    cfg = json.loads(zenoh_config(ZenohSettings(local_port=7447)).get_json("listen/endpoints"))
    assert cfg and all(e.startswith("tcp/127.0.0.1:") for e in cfg)
    given = ZenohSettings(connect=("tcp/127.0.0.1:9",), local_port=7447)
    assert not given.on_local_bus
    assert json.loads(zenoh_config(given).get_json("listen/endpoints")) == []
    off = ZenohSettings(local_port=0)
    assert not off.on_local_bus
    assert json.loads(zenoh_config(off).get_json("connect/endpoints")) == []
