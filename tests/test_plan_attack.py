"""A forged plan never moves the controller's set-points (``mpm sim`` as a real process).

The attacker is its own process with its own Zenoh session (:mod:`tests.plan_attacker`):
an unsigned plan and one signed with keys the site does not trust are refused by the
controller itself; the genuine plan (the run's monitor and approver keys) is admitted and
its set-point is what the controller then publishes.
"""

from __future__ import annotations

import os
import queue
import subprocess
import sys

from monitor.wire import payload as pl
from monitor.wire.transport import open_session
from tests.plan_helpers import genuine_bundle, step_plan
from tests.signing_helpers import local_signer
from tests.sim_process import SimProcess
from tests.zenoh_helpers import free_endpoint, peer, wait_for


def test_forged_plans_are_refused_and_the_genuine_one_runs() -> None:
    endpoint = free_endpoint()
    sim = SimProcess("nominal", "--speed", "300", "--duration-h", "4", "--listen", endpoint)
    try:
        ready = sim.wait_event("ready")
        version = int(ready["model_version"])
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
        attacker = subprocess.run(
            [sys.executable, "-m", "tests.plan_attacker", endpoint, str(version)],
            capture_output=True, text=True, timeout=60, env=env,
        )  # fmt: skip
        assert attacker.returncode == 0, attacker.stdout + attacker.stderr
        assert attacker.stdout.count('"put"') == 2
        for _ in range(2):
            refused = sim.wait_event("plan_refused")
            assert refused["reason"].startswith("signature"), refused
        load: queue.SimpleQueue[float] = queue.SimpleQueue()
        with open_session(peer(connect=endpoint)) as session:
            sub = session.declare_subscriber(
                "mpm/mill/sp/LOAD",
                lambda s: load.put(pl.decode_sample(s.payload.to_bytes(), "LOAD").value),
            )
            pub = session.declare_publisher("mpm/mill/plan/approved")
            wait_for(lambda: bool(pub.matching_status.matching), 15, "the controller")
            plan = step_plan(version=version, load=0.43, plan_id="mill-plan-genuine")
            pub.put(genuine_bundle(plan, local_signer("monitor"), local_signer("approval")))
            admitted = sim.wait_event("plan_admitted")
            assert admitted["plan_id"] == "mill-plan-genuine"
            seen: list[float] = []

            def drained() -> bool:
                while not load.empty():
                    seen.append(load.get())
                return 0.43 in seen

            wait_for(drained, 30, "the plan's LOAD set-point on the bus")
            assert 0.30 not in seen  # the forged plans never ran
            sub.undeclare()
    finally:
        sim.kill()
