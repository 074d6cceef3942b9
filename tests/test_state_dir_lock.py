"""One monitor per state dir (unless members of one group), and ``mpm status`` naming
each monitor: real ``mpm`` processes on a local bus of their own, real lock files."""

from __future__ import annotations

import json
import re
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from monitor.demo.json_lines import JsonLines
from tests.local_machine import Machine
from tests.zenoh_helpers import wait_for

REFUSAL_BOUND_S = 2.0  # the bound for the refusal; the wait below allows start-up
START_BOUND_S = 30.0


@pytest.fixture
def machine(tmp_path: Path) -> Iterator[Machine]:
    m = Machine(tmp_path)
    try:
        yield m
    finally:
        m.close()


def ready(proc: subprocess.Popen[str]) -> dict[str, object]:
    assert proc.stdout is not None
    lines = JsonLines(proc.stdout)
    line = lines.wait("ready", timeout=START_BOUND_S)
    return line


def refused(machine: Machine, *extra: str) -> tuple[int, str, float]:
    """Exit code, stderr and wall time of a monitor that should be refused."""
    t0 = time.monotonic()
    done = machine.run("monitor", "--state-dir", str(machine.state), *extra)
    return done.returncode, done.stderr, time.monotonic() - t0


def test_second_monitor_on_a_held_state_dir_exits_2_naming_the_holder(machine: Machine) -> None:
    first = machine.monitor(output=True)
    holder = ready(first)
    code, err, took = refused(machine)
    print(f"refused in {took:.2f} s (the issue's bound: {REFUSAL_BOUND_S} s)")
    assert code == 2, err
    (line,) = err.strip().splitlines()
    assert str(machine.state) in line and "held by monitor" in line
    assert f"monitor {holder['monitor']}" in line and f"pid {first.pid}" in line
    assert "--member" in line  # and what to do about it
    assert first.poll() is None  # the holder is untouched


def test_the_lock_goes_with_its_holder(machine: Machine) -> None:
    first = machine.monitor(output=True)
    ready(first)
    first.terminate()
    first.wait(15)
    second = machine.monitor(output=True)
    assert ready(second)["state_dir"] == str(machine.state)


def test_members_of_one_group_share_a_state_dir_other_groups_do_not(machine: Machine) -> None:
    a = machine.monitor("--member", "a", "--group", "g", output=True)
    ready(a)
    b = machine.monitor("--member", "b", "--group", "g", output=True)
    ready(b)
    code, err, _ = refused(machine, "--member", "c", "--group", "other")
    assert code == 2 and "another group: g" in err, err
    code, err, _ = refused(machine)  # a monitor on its own is refused too
    assert code == 2 and "member a of group g" in err, err


def test_status_names_each_monitor_and_counts_samples(machine: Machine, tmp_path: Path) -> None:
    machine.start("sim", "nominal", "--speed", "30")
    one = machine.monitor(output=True)
    two = machine.monitor(state=tmp_path / "other", output=True)
    ids = {ready(one)["monitor"], ready(two)["monitor"]}

    answers: list[list[dict[str, Any]]] = []

    def both() -> bool:
        # Keep the answer that named both: a later query on a loaded machine can miss a
        # monitor's reply within status's timeout, which says nothing about the monitors.
        done = machine.run("status", "--json")
        if done.returncode != 0:
            return False
        answers.append(json.loads(done.stdout))
        return {h["monitor"]["id"] for h in answers[-1]} == ids

    wait_for(both, timeout=START_BOUND_S, what="both monitors' health")
    healths = answers[-1]
    assert sorted(h["monitor"]["id"] for h in healths) == sorted(ids)
    assert {h["monitor"]["state_dir"] for h in healths} == {
        str(machine.state.resolve()),
        str((tmp_path / "other").resolve()),
    }
    for h in healths:  # nine signals a sample: samples are values / 9
        assert h["samples_in"] == h["values_in"] // 9 and h["samples_in"] > 0
    text: list[str] = []

    def two_lines() -> bool:
        text[:] = machine.run("status").stdout.splitlines()
        return len(text) == 2

    wait_for(two_lines, timeout=START_BOUND_S, what="a status line per monitor")
    assert text[0] != text[1]
    for line in text:
        m = re.match(r"mill \[monitor (\w+), pid (\d+) on .+, state dir (.+)\]: ", line)
        assert m and m.group(1) in ids, line
        assert re.search(r"lag (\d+\.\d\d|-) s$", line), line  # rounded


def test_status_tells_no_monitor_from_a_monitor_serving_nothing(machine: Machine) -> None:
    done = machine.run("status", "--timeout", "1")
    assert done.returncode == 1 and "none is running" in done.stderr, done.stderr
    mon = machine.monitor(output=True)
    holder = ready(mon)
    done = machine.run("status", "--timeout", "1")
    assert done.returncode == 1, done.stderr
    assert f"1 monitor running ({holder['monitor']}) but serving no plant" in done.stderr
