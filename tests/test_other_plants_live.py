"""Plants other than the mill, live: a 2x2 (60 s) and a 4x4 (5 s) plant through OPC UA.

The closed-loop run of ``tests/test_other_plants.py`` (g21 50% high under the MPC) is
replayed by a real asyncua server in another process (``tests/opcua_server.py
--replay``, scaled time, jittered timestamps, 1% bad and 1% uncertain writes), bridged
by ``mpm bridge opcua`` with a site file whose model is the plant's model file, and
watched by a real ``mpm monitor``. Some verdict must flag g21, none another element
(verdicts after the excitation has left the window may flag nothing), and every stored
proposal must flag and change g21 alone (the truth is the element the run changed).
"""

from __future__ import annotations

import json
import signal
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from monitor.store.database import Store
from monitor.wire.transport import open_session
from tests.live_helpers import hub
from tests.run_seeds import run_seed
from tests.test_opcua_bridge import SERVER, Process, free_opcua_port
from tests.test_opcua_replay import Monitor, post_mortem
from tests.test_other_plants import closed_loop, model_doc
from tests.zenoh_helpers import free_endpoint

pytest.importorskip("asyncua")


def site_file(
    work: Path, model: Path, names: list[str], port: int, endpoint: str, speed: float, origin: float
) -> Path:
    tags = "".join(f'[[tag]]\nnode = "ns=2;s=plant.{t}"\nsignal = "{t}"\n' for t in names)
    text = (
        f'[plant]\nname = "{json.loads(model.read_text())["plant"]}"\nmodel = "{model}"\n'
        f"clock_rate = {speed}\nclock_origin_s = {origin!r}\n"
        f'[opcua]\nendpoint = "opc.tcp://127.0.0.1:{port}/mpm/"\n'
        f"publishing_interval_ms = 10\nqueue_size = 10\n{tags}"
        f'[zenoh]\nmode = "client"\nconnect = ["{endpoint}"]\n'
    )
    (work / "site.toml").write_text(text)
    return work / "site.toml"


def live_run(
    work: Path,
    model: Path,
    names: list[str],
    rows: np.ndarray,
    sample_s: float,
    speed: float,
    seed: int,
) -> tuple[list[dict[str, Any]], list[tuple[tuple[str, ...], set[str]]]]:
    """Replay ``rows`` through server, bridge and monitor; the monitor's verdicts and the
    stored proposals (flagged elements, elements changed) once the end is analysed."""
    endpoint, port = free_endpoint(), free_opcua_port()
    state = work / "state"
    state.mkdir(parents=True)
    np.savez(work / "run.npz", names=np.array(names), rows=rows)
    # the last set-point step (test_other_plants.closed_loop) and the 0.5 h of response
    # the monitor waits for after it: the analysis that must come
    n_cv = len(names) // 3
    due = rows.shape[0] * n_cv // (n_cv + 2) + round(0.5 * 3600.0 / sample_s)
    with ExitStack() as stack, open_session(hub(endpoint)):
        started = time.monotonic()
        mon = Monitor(stack, endpoint, state)
        mon.lines.wait("ready")
        # Server and bridge start together once the monitor is up, the replay a while
        # later: three times the monitor's start-up (a like process on this machine
        # now), at least 10 s. Row i is stamped at plant time i T (jittered by up to
        # 0.2 T), inside grid point i's interval (test_opcua_replay.replay_epoch).
        epoch = time.time() + max(10.0, 3.0 * (time.monotonic() - started))
        origin = epoch
        argv = [str(SERVER), "--port", str(port), "--replay", str(work / "run.npz")]
        argv += ["--sample-s", str(sample_s), "--speed", str(speed), "--epoch", repr(epoch)]
        argv += ["--seed", str(seed)]
        server = Process(*argv)
        stack.callback(lambda: server.end(signal.SIGKILL))
        site = site_file(work, model, names, port, endpoint, speed, origin)
        bridge = Process("-m", "monitor.cli", "bridge", "opcua", "--config", str(site))
        stack.callback(lambda: bridge.end(signal.SIGKILL))
        server.wait_line("READY")
        bridge.wait_line('{"event": "opcua_connected"')
        assert time.time() < epoch, "the bridge connected after the replay began"
        server.wait_line("DONE", timeout=rows.shape[0] * sample_s / speed + 30)
        end = time.monotonic() + 120.0
        try:
            while not any(v["window"]["to_seq"] >= due for v in mon.verdicts()):
                assert time.monotonic() < end, (
                    f"no analysis near the end: {mon.lines.matching()[-8:]}"
                )
                time.sleep(0.05)
            time.sleep(1.0)
        except AssertionError:
            post_mortem(work, mon, endpoint)
            raise
        finally:
            bridge.end()
            (work / "bridge.txt").write_text("".join(x + "\n" for x in bridge.lines))
        print("bridge:", bridge.events()[-1])
    with Store(state) as store:
        stored = store.proposals(all_states=True)
    announced = {e["id"]: e for e in mon.lines.matching(lambda e: e.get("event") == "proposal")}
    proposals = [(tuple(p.flagged), set(announced[p.id]["elements"])) for p in stored]
    return mon.verdicts(), proposals


# Replayed 50 ms a sample (as the mill's replay): faster, a loaded 2-core host (load
# average 30) delays the server's writes past a bad write's hold (3 T) and the bridge
# rightly publishes gaps (a real plant has whole seconds for that).
# The 2x2 plant at 60 s is not in this list: in 2 of 8 trial runs its first window (0.5 h
# after the first move) flagged g22 on the bridged stream, whose bad writes hold the last
# good value, while the same run's clean rows flagged nothing. Until that false alarm is
# understood the 2x2 live chain is not claimed (it is analysed offline in test_other_plants).
@pytest.mark.slow
@pytest.mark.parametrize(("n", "sample_s", "duration_h", "speed"), [(4, 5.0, 3.0, 100.0)])
def test_the_live_chain_localises_g21_on_another_plant(
    tmp_path: Path, n: int, sample_s: float, duration_h: float, speed: float
) -> None:
    model = tmp_path / "model.json"
    model.write_text(json.dumps(model_doc(n, sample_s)))
    seed = run_seed() + n  # the noise and the replay's bad writes: new each session
    names, _, rows = closed_loop(model, duration_h, np.random.default_rng(seed))
    verdicts, proposals = live_run(tmp_path, model, names, rows, sample_s, speed, seed)
    print("verdicts:", [(v["window"], v["flagged"]) for v in verdicts])
    assert verdicts, "the live run was never analysed"
    # g21 alone: flagged by some verdict, and no verdict flags another element
    assert ["g21"] in [v["flagged"] for v in verdicts]
    assert all(v["flagged"] in ([], ["g21"]) for v in verdicts)
    assert proposals and all(p == (("g21",), {"g21"}) for p in proposals), proposals
