"""The same run through OPC UA and through Zenoh: the monitor's verdicts and proposal agree.

"The same run" is the study's mismatch run of ``gain-g21`` (seed 101, the first
``ROWS`` samples, 10 s apart): once published on Zenoh by the recorded-plant stand-in
(as ``mpm sim`` would), once replayed by a real asyncua server in another process
(``tests/opcua_server.py --replay``, ``SPEED`` times faster than it ran, source
timestamps jittered, 1% of writes bad and 1% uncertain) and bridged by ``mpm bridge
opcua`` with ``clock_rate = SPEED``. A real ``mpm monitor`` process watches each.
Bad and uncertain writes make the bridge hold a tag's previous value, so the numbers
differ a little; the verdicts (which windows, which elements) and the proposal (g21
alone, its gain) must not.
"""

from __future__ import annotations

import itertools
import json
import signal
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from monitor.store.database import Store
from monitor.wire.payload import decode_sample
from monitor.wire.transport import open_session
from sim.model import CV_NAMES, MV_NAMES
from tests.live_helpers import RecordedPlant, hub, trajectory_rows
from tests.secure_zenoh import MpmProcess
from tests.test_opcua_bridge import SERVER, Process, free_opcua_port
from tests.zenoh_helpers import free_endpoint

pytest.importorskip("asyncua")

ROWS = 960  # 2 h 40 min: the LOAD step at 1 h, analysed at 1.5 h and 2.5 h
MAX_INTERVAL = 360  # samples between analyses while excitation holds (1 h, the default)
SPEED = 200.0
T = 10.0
MODEL = Path(__file__).parents[1] / "sim" / "models" / "milling.toml"
TAGS = [*MV_NAMES, *CV_NAMES, *(f"{c}_SP" for c in CV_NAMES)]


class Monitor(MpmProcess):
    def __init__(self, stack: ExitStack, endpoint: str, state: Path, extra: str = "") -> None:
        config = state.parent / "monitor.toml"
        config.write_text(f'[zenoh]\nmode = "client"\nconnect = ["{endpoint}"]\n{extra}')
        super().__init__(stack, "monitor", "--config", str(config), "--state-dir", str(state))

    def verdicts(self) -> list[dict[str, Any]]:
        return self.lines.matching(lambda e: e.get("event") == "verdict")


def outcome(mon: Monitor, state: Path, first_seq: int) -> dict[str, Any]:
    """What the monitor concluded: each verdict's window (seqs from the run's first
    sample) and flagged elements, and the stored proposals' elements and gains."""
    verdicts = [
        (
            v["window"]["from_seq"] - first_seq,
            v["window"]["to_seq"] - first_seq,
            tuple(v["flagged"]),
        )
        for v in mon.verdicts()
        if v["window"]["to_seq"] < first_seq + ROWS
    ]
    with Store(state) as store:
        stored = store.proposals(all_states=True)
    last = {e["id"]: e for e in mon.lines.matching(lambda e: e.get("event") == "proposal")}
    proposals = [(tuple(p.flagged), last[p.id]["elements"]) for p in stored if p.id in last]
    assert len(proposals) == len(stored), "a stored proposal was never announced"
    return {"verdicts": verdicts, "proposals": proposals}


def settle(mon: Monitor, last_seq: int, timeout: float = 60.0) -> None:
    """Until a verdict's window reaches within one analysis interval of ``last_seq``."""
    end = time.monotonic() + timeout
    while not any(v["window"]["to_seq"] > last_seq - MAX_INTERVAL for v in mon.verdicts()):
        assert time.monotonic() < end, f"no analysis near the end: {mon.lines.matching()[-8:]}"
        time.sleep(0.05)
    time.sleep(1.0)


def post_mortem(work: Path, mon: Monitor, endpoint: str) -> None:
    """The monitor's events and health (``mpm status``) into ``work``, for a failure."""
    events = mon.lines.matching()
    (work / "monitor.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    status = subprocess.run(
        [sys.executable, "-m", "monitor.cli", "status", "--connect", endpoint, "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    (work / "status.json").write_text(status.stdout + status.stderr)


def zenoh_run(tmp: Path, rows: np.ndarray) -> dict[str, Any]:
    endpoint = free_endpoint()
    state = tmp / "zenoh" / "state"
    state.mkdir(parents=True)
    with ExitStack() as stack, open_session(hub(endpoint)) as session:
        mon = Monitor(stack, endpoint, state)
        mon.lines.wait("ready")
        plant = RecordedPlant(session, "mill", rows)
        plant.publish(rows.shape[0])
        settle(mon, rows.shape[0] - 1)
        plant.close()
    return outcome(mon, state, 0)


def site_file(tmp: Path, port: int, endpoint: str, origin: float, speed: float = SPEED) -> Path:
    tags = "".join(f'[[tag]]\nnode = "ns=2;s=plant.{t}"\nsignal = "{t}"\n' for t in TAGS)
    text = (
        f'[plant]\nname = "mill"\nmodel = "{MODEL}"\nclock_rate = {speed}\n'
        f"clock_origin_s = {origin!r}\n"
        f'[opcua]\nendpoint = "opc.tcp://127.0.0.1:{port}/mpm/"\n'
        f"publishing_interval_ms = 10\nqueue_size = 10\n{tags}"
        f'[zenoh]\nmode = "client"\nconnect = ["{endpoint}"]\n'
    )
    (tmp / "site.toml").write_text(text)
    return tmp / "site.toml"


def replay_epoch(lead_s: float, speed: float = SPEED) -> tuple[float, float]:
    """Wall time of row 0, ``lead_s`` from now, and the bridge's clock origin: row ``i``
    is written and stamped at plant time ``i T`` (jittered by up to 0.2 T), inside grid
    point ``i``'s interval ``((i - 1/2) T, (i + 1/2) T]``, so the replayed run keeps its
    seqs. (At ``(i - 1/2) T``, on the interval's edge, the jitter put half the rows in
    the grid point before.)"""
    epoch = time.time() + lead_s
    return epoch, epoch


def opcua_run(
    tmp: Path,
    rows: np.ndarray,
    kill_at: int | None = None,
    monitor_extra: str = "",
    speed: float = SPEED,
) -> dict[str, Any]:
    """The replay through the bridge; ``kill_at``: SIGKILL the server at that row and
    restart it 2 s (wall) later. The result has the bridge's published seqs of LOAD."""
    endpoint = free_endpoint()
    port = free_opcua_port()
    work = tmp / "opcua"
    state = work / "state"
    state.mkdir(parents=True)
    np.savez(work / "run.npz", names=np.array(TAGS), rows=rows)
    load: dict[int, float] = {}
    with ExitStack() as stack, open_session(hub(endpoint)) as session:

        def on_load(sample: zenoh.Sample) -> None:
            got = decode_sample(sample.payload.to_bytes())
            load[got.seq] = got.value

        session.declare_subscriber("mpm/mill/cv/LOAD", on_load)
        started = time.monotonic()
        mon = Monitor(stack, endpoint, state, monitor_extra)
        mon.lines.wait("ready")
        # server and bridge start together, the replay three times the monitor's
        # start-up later (at least 10 s): processes start slowly on a loaded machine
        epoch, origin = replay_epoch(max(10.0, 3.0 * (time.monotonic() - started)), speed)
        argv = [str(SERVER), "--port", str(port), "--replay", str(work / "run.npz")]
        argv += ["--speed", str(speed), "--epoch", repr(epoch), "--seed", "22"]
        server = Process(*argv)
        stack.callback(lambda: server.end(signal.SIGKILL))
        bridge = Process(
            "-m",
            "monitor.cli",
            "bridge",
            "opcua",
            "--config",
            str(site_file(work, port, endpoint, origin, speed)),
        )
        stack.callback(lambda: bridge.end(signal.SIGKILL))
        server.wait_line("READY")
        bridge.wait_line('{"event": "opcua_connected"')
        assert time.time() < epoch, "the bridge connected after the replay began"
        first_seq = 0
        if kill_at is not None:
            # the stand-in starts now (a process starts slowly on a loaded machine) and
            # serves from 2 s after the kill on
            kill = epoch + kill_at * T / speed
            spare = Process(*argv, "--not-before", repr(kill + 2.0))
            stack.callback(lambda: spare.end(signal.SIGKILL))
            time.sleep(max(0.0, kill - time.time()))
            server.end(signal.SIGKILL)
            server = spare
            server.wait_line("READY")
        server.wait_line("DONE", timeout=ROWS * T / speed + 30)
        try:
            settle(mon, first_seq + rows.shape[0] - 1)
        except AssertionError:
            post_mortem(work, mon, endpoint)
            raise
        finally:
            bridge.end()
            print(bridge.lines[-3:])
            (work / "bridge.txt").write_text("".join(x + "\n" for x in bridge.lines))
        stopped = bridge.events()[-1]
    result = outcome(mon, state, first_seq)
    result["bridge"] = stopped
    result["load"] = load
    return result


@pytest.fixture(scope="module")
def rows() -> np.ndarray:
    return trajectory_rows("gain-g21")[:ROWS]


@pytest.mark.slow
def test_the_opcua_replay_gives_the_verdicts_and_proposal_of_the_zenoh_stream(
    rows: np.ndarray, tmp_path: Path
) -> None:
    opc = opcua_run(tmp_path, rows)
    zen = zenoh_run(tmp_path, rows)
    print("zenoh:", zen["verdicts"], "\nopcua:", opc["verdicts"], "\nbridge:", opc["bridge"])
    # the replay really was degraded: bad and uncertain writes reached the bridge
    assert opc["bridge"]["bad"] > 0 and opc["bridge"]["uncertain"] > 0
    assert zen["verdicts"], "the Zenoh run was never analysed"
    assert opc["verdicts"] == zen["verdicts"]
    assert [f for f, _ in opc["proposals"]] == [f for f, _ in zen["proposals"]] == [("g21",)]
    (_, got), (_, want) = opc["proposals"][0], zen["proposals"][0]
    # the gain correction agrees to a tenth of the change it proposes
    change = want["g21"]["k"] - want["g21"]["before"]["k"]
    print(f"g21 k: zenoh {want['g21']['k']:.6g}, opcua {got['g21']['k']:.6g}")
    assert abs(got["g21"]["k"] - want["g21"]["k"]) < 0.1 * abs(change)


KILL_AT = 20  # early: the gap and the warm-up after it end before the LOAD step at 360
# Half the equivalence run's speed: the client's reconnect (new session, subscriptions
# restored) took up to 17 s of wall time at load 25, which at 200x is 340 rows and
# swallowed the LOAD step; at 100x the outage must pass 25 s to reach it.
RESTART_SPEED = 100.0


@pytest.mark.slow
def test_a_server_killed_and_restarted_midway_loses_no_verdict_and_invents_no_sample(
    rows: np.ndarray, tmp_path: Path
) -> None:
    """SIGKILL the replay server at row 20 and serve again 2 s (200 plant s) later: the
    stream has one gap and no invented value, and the monitor (15 min warm-up after the
    gap) still analyses at 540 and 900 and proposes g21 alone."""
    opc = opcua_run(tmp_path, rows, KILL_AT, "[monitor]\nwarmup_h = 0.25\n", RESTART_SPEED)
    print("opcua:", opc["verdicts"], "\nbridge:", opc["bridge"])
    assert opc["bridge"]["outages"] >= 1
    seqs = sorted(s for s in opc["load"] if 0 <= s < ROWS)
    holes = [(a, b) for a, b in itertools.pairwise(seqs) if b - a > 1]
    assert len(holes) == 1, f"one gap, the outage: {holes}"
    (a, b) = holes[0]
    assert a >= KILL_AT - 1 and b - a > 1.0 * RESTART_SPEED / T / 2, holes  # 1 s of 2 s
    # nothing invented: every published LOAD is its row's value or, held over a bad or
    # uncertain write, a value of the three rows before it
    col = TAGS.index("LOAD")
    for s in seqs:
        assert opc["load"][s] in rows[max(0, s - 3) : s + 1, col], s
    assert [to for _, to, _ in opc["verdicts"]] == [540, 900]
    assert all(frm > b and flagged == ("g21",) for frm, _, flagged in opc["verdicts"])
    assert [f for f, _ in opc["proposals"]] == [("g21",)]
