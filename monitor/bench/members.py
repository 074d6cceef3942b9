"""Several monitors sharing plants, one killed midway: ``members`` of ``mpm bench --live-only``.

Three ``mpm monitor --member`` processes (client mode, one shared state directory)
meet through one Zenoh router, the publisher process's session
(:mod:`monitor.bench.live_publisher` with ``--router``), which plays ``plants`` plants
at a speed that makes their load that of ``equivalent`` real-time plants. Midway
through the run the member owning the most plants is SIGKILLed; the survivors take
its plants over (rendezvous hashing) and rebuild their windows from the history
queryable, which serves every row published so far. Measured:

* ``takeover_s``: SIGKILL to the last of the victim's plants built again by a
  survivor (its ``plant`` line), the target at most 5 s;
* ``verdicts_lost`` / ``verdicts_twice``: once the analyses have drained, the
  ``(plant, window)`` pairs in the store against the expected set, the windows of the
  plants no kill touched (every plant plays the same rows, so each is due the same
  windows), and the pairs printed by more than one monitor.
"""

from __future__ import annotations

import collections
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from monitor.config import Config
from monitor.demo.children import Child, free_endpoint, stop_all
from monitor.runtime.membership import assignment
from monitor.store.database import Store

__all__ = ["members_check", "members_line"]

MEMBERS = ("m1", "m2", "m3")
TAKEOVER_TARGET_S = 5.0
QUIET_S = 20.0
GIVE_UP_S = 90.0


def _config_text(endpoint: str, config: Config, workers: int) -> str:
    m = config.monitor
    return (
        f'[zenoh]\nmode = "client"\nconnect = ["{endpoint}"]\n\n[monitor]\n'
        f"check_interval_h = {m.check_interval_h!r}\nmax_interval_h = {m.max_interval_h!r}\n"
        f"analysis_workers = {workers}\n"
    )


def _windows(state: Path, plants: list[str]) -> dict[str, list[int]]:
    with Store(state) as store:
        return {p: sorted(v["window"]["to_seq"] for v in store.verdicts(p)) for p in plants}


def members_check(
    config: Config,
    *,
    plants: int = 30,
    equivalent: int = 10_000,
    rows: int = 1116,
    history_rows: int = 576,
    workers: int = 1,
    timeout: float = 120.0,
    drain_s: float = 900.0,
) -> dict[str, Any]:
    """The run of the module docstring; what it measured."""
    speed = equivalent / plants
    ids = [f"b{i:04d}" for i in range(plants)]
    owners = assignment(ids, MEMBERS)
    by_member = collections.Counter(owners.values())
    victim = max(MEMBERS, key=lambda m: (by_member[m], m))
    lost = sorted(p for p, o in owners.items() if o == victim)
    after = assignment(ids, [m for m in MEMBERS if m != victim])
    endpoint = free_endpoint()
    seen: dict[str, list[tuple[float, dict[str, Any]]]] = {m: [] for m in MEMBERS}
    lock = threading.Lock()

    def keep(member: str) -> Any:
        def on_line(line: dict[str, Any]) -> None:
            with lock:
                seen[member].append((time.monotonic(), line))

        return on_line

    children: list[Child | None] = []
    with tempfile.TemporaryDirectory(prefix="mpm-bench-members-") as tmp:
        state = Path(tmp) / "state"
        cfg = Path(tmp) / "mpm.toml"
        cfg.write_text(_config_text(endpoint, config, workers))
        try:
            pub_args = ["--listen", endpoint, "--plants", str(plants), "--rows", str(rows)]
            pub_args += ["--history-rows", str(history_rows), "--speed", str(speed)]
            pub_args += ["--timeout", str(timeout), "--router"]
            pub = Child("bench router", pub_args, module="monitor.bench.live_publisher")
            children.append(pub)
            pub.wait(lambda i: i.get("event") == "ready", timeout, "its ready line")
            mons: dict[str, Child] = {}
            for m in MEMBERS:
                argv = ["monitor", "--config", str(cfg), "--state-dir", str(state)]
                mons[m] = Child(m, [*argv, "--member", m, "--group", "bench"], keep(m))
                children.append(mons[m])
            for mon in mons.values():
                mon.wait(lambda i: i.get("event") == "ready", timeout, "its ready line")
            pub.wait(lambda i: i.get("event") == "serving", timeout, "all plants served")
            wall_s = (rows - history_rows) * 10.0 / speed
            time.sleep(wall_s / 2.0)
            killed = time.monotonic()
            mons[victim].proc.kill()
            mons[victim].proc.wait(10)
            rebuilt: dict[str, float] = {}
            end = killed + timeout
            while len(rebuilt) < len(lost) and time.monotonic() < end:
                with lock:
                    for m in MEMBERS:
                        if m == victim:
                            continue
                        for t, line in seen[m]:
                            p = line.get("plant")
                            if line.get("event") == "plant" and p in lost and t >= killed:
                                rebuilt.setdefault(p, t - killed)
                time.sleep(0.05)
            pub.wait(lambda i: i.get("event") == "done", wall_s + timeout, "the end of the run")
            # Drain: until every plant has the reference windows and nothing has been
            # recorded for a while (or for a long while: the rest is not coming).
            reference_plants = [p for p in ids if p not in lost]
            deadline, last, still = time.monotonic() + drain_s, -1, time.monotonic()
            while time.monotonic() < deadline:
                got = _windows(state, ids)
                total = sum(len(w) for w in got.values())
                if total != last:
                    last, still = total, time.monotonic()
                quiet = time.monotonic() - still
                ref = got[reference_plants[0]] if reference_plants else []
                if (quiet > QUIET_S and all(got[p] == ref for p in ids)) or quiet > GIVE_UP_S:
                    break
                time.sleep(1.0)
            drained_s = time.monotonic() - killed
        finally:
            stop_all(children)
        got = _windows(state, ids)
    expected = set(got[reference_plants[0]]) if reference_plants else set()
    if any(set(got[p]) != expected for p in reference_plants):  # the reference disagrees
        expected = set.intersection(*(set(got[p]) for p in reference_plants))
    missing = sorted((p, w) for p in ids for w in expected - set(got[p]))
    extra = sorted((p, w) for p in ids for w in set(got[p]) - expected)
    printed = collections.Counter(
        (line["plant"], line["window"]["to_seq"])
        for m in MEMBERS
        for _t, line in seen[m]
        if line.get("event") == "verdict"
    )
    twice = sorted(k for k, n in printed.items() if n > 1)
    takeover = max(rebuilt.values()) if len(rebuilt) == len(lost) else None
    return {
        "members": len(MEMBERS),
        "plants": plants,
        "equivalent_plants": equivalent,
        "speed": speed,
        "analysis_workers_per_member": workers,
        "victim": victim,
        "victim_plants": len(lost),
        "plants_per_member_after": dict(collections.Counter(after.values())),
        "takeover_s": takeover,
        "takeover_s_median": statistics.median(rebuilt.values()) if rebuilt else None,
        "plants_taken_over": len(rebuilt),
        "takeover_ok": takeover is not None and takeover <= TAKEOVER_TARGET_S,
        "windows_per_plant": len(expected),
        "verdicts_stored": sum(len(w) for w in got.values()),
        "verdicts_expected": len(expected) * plants,
        "verdicts_lost": len(missing),
        "verdicts_lost_first": [list(k) for k in missing[:10]],
        "verdicts_unexpected": len(extra),
        "verdicts_twice": len(twice),
        "drained_s_after_kill": drained_s,
        "no_verdict_lost": not missing and not twice,
    }


def members_line(c: dict[str, Any]) -> str:
    """The several-monitors run in one line."""
    took = "never" if c["takeover_s"] is None else f"{c['takeover_s']:.2f} s"
    return (
        f"{c['members']} monitors, load of {c['equivalent_plants']} plants ({c['plants']} at "
        f"{c['speed']:.0f}x): {c['victim']} SIGKILLed midway, its {c['victim_plants']} plants "
        f"served again after {took}; verdicts {c['verdicts_stored']} of "
        f"{c['verdicts_expected']} expected, lost {c['verdicts_lost']}, twice "
        f"{c['verdicts_twice']}"
    )
