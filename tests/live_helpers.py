"""A plant stand-in for monitor tests: an offline closed-loop run played onto the keys.

:class:`RecordedPlant` publishes a precomputed trajectory (``sim.closed_loop``) sample
by sample with the live payload functions, declares the controller's liveliness
token and answers the ``model`` and ``history`` queryables like ``mpm sim`` does, so a
test controls exactly when each sample goes out (late joins, restarts, gaps).
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from monitor.config import load_config
from monitor.demo.json_lines import JsonLines
from monitor.operations.keys import signer_for
from monitor.runtime.streams import signal_names
from monitor.study import run_streams, simulate_run
from monitor.wire import payload as pl
from monitor.wire.signing import seal
from monitor.wire.transport import ZenohSettings, keys
from sim.model import CV_NAMES, MV_NAMES, SAMPLE_TIME_H, paper_model
from sim.model_messages import model_message_from_matrix
from sim.operating_point import PAPER_OPERATING_POINT as OP
from sim.scenario import load_scenario

SIGNALS = signal_names(MV_NAMES, CV_NAMES)
T = SAMPLE_TIME_H


@functools.lru_cache(maxsize=8)
def trajectory_rows(scenario: str, seed: int | None = None, run: int = 1) -> np.ndarray:
    """Rows (MV, CV, SP) of the study's closed-loop run (``run`` 1 = mismatch, 0 = nominal)."""
    sc = load_scenario(scenario)
    model = paper_model()
    plant = sc.plant_model(model) if run == 1 else model
    rng = run_streams(sc.seed if seed is None else seed)[run]
    traj = simulate_run(sc, plant, model, load_config(), rng)
    rows = np.hstack([traj.u, traj.y, traj.r])
    rows.setflags(write=False)
    return rows


def hub(endpoint: str) -> ZenohSettings:
    """A router-mode session listening on ``endpoint``: the zenohd stand-in every test
    process connects to (peers do not forward to each other)."""
    return ZenohSettings(mode="router", listen=(endpoint,))


class Collect:
    """A sink keeping what the daemon reports."""

    def __init__(self) -> None:
        self.verdicts: list[dict[str, Any]] = []
        self.events: list[dict[str, Any]] = []

    def samples(self, *args: Any) -> None:
        return None

    def analysis(self, plant: str, verdict: dict[str, Any]) -> None:
        self.verdicts.append(verdict)

    def event(self, plant: str, event: dict[str, Any]) -> None:
        self.events.append(event)


class RecordedPlant:
    """Publishes ``rows`` for ``plant`` on ``session`` (see the module docstring)."""

    def __init__(self, session: zenoh.Session, plant: str, rows: np.ndarray) -> None:
        self.session = session
        self.plant = plant
        self.rows = rows
        self.k = keys("mpm", plant)
        self.model = model_message_from_matrix(paper_model(), OP, plant=plant)
        self.sent = 0
        self.lock = threading.Lock()
        self.pubs = [
            session.declare_publisher(
                f"{self.k.root}/{sig}", congestion_control=zenoh.CongestionControl.BLOCK
            )
            for sig in SIGNALS
        ]
        self.signer = signer_for(ZenohSettings(), "controller")
        self.approved: list[bytes] = []
        self.decl = [
            session.declare_queryable(self.k.model, self._model),
            session.declare_queryable(self.k.history, self._history),
            session.declare_subscriber(self.k.approved, self._approved),
        ]
        self.token = session.liveliness().declare_token(self.k.alive_controller)
        session.put(self.k.model, self.signed_model())

    def signed_model(self) -> bytes:
        """The model announcement, signed with the controller key as ``mpm sim`` signs it."""
        return seal("model", pl.encode_model(self.model), self.signer)

    def _model(self, query: zenoh.Query) -> None:
        query.reply(self.k.model, self.signed_model())

    def _history(self, query: zenoh.Query) -> None:
        with self.lock:
            n = self.sent
        rows = self.rows[:n]
        groups: dict[str, dict[str, list[float]]] = {"mv": {}, "cv": {}, "sp": {}}
        for j, sig in enumerate(SIGNALS):
            kind, name = sig.split("/")
            groups[kind][name] = rows[:, j].tolist()
        reply = pl.HistoryReply(
            schema=pl.SCHEMA_VERSION,
            plant=self.plant,
            seq_from=0,
            seq_to=n,
            sample_time_h=T,
            mv=groups["mv"],
            cv=groups["cv"],
            sp=groups["sp"],
            model_versions=[self.model],
        )
        query.reply(self.k.history, seal("history", pl.encode_history(reply), self.signer))

    def _approved(self, sample: zenoh.Sample) -> None:
        self.approved.append(sample.payload.to_bytes())

    def publish(self, upto: int, skip: Callable[[int, int], bool] | None = None) -> None:
        """Put samples ``sent .. upto-1`` (``skip(seq, column)`` leaves a sample out)."""
        for n in range(self.sent, upto):
            for j, pub in enumerate(self.pubs):
                if skip is None or not skip(n, j):
                    pub.put(
                        pl.encode_sample(n, n * T, float(self.rows[n, j])),
                        timestamp=self.session.new_timestamp(),
                    )
            with self.lock:
                self.sent = n + 1

    def close(self) -> None:
        self.token.undeclare()
        for d in [*self.decl, *self.pubs]:
            d.undeclare()


def reap(proc: subprocess.Popen[str]) -> None:
    """Kill ``proc`` if it still runs, wait for it and close its pipe."""
    if proc.poll() is None:
        proc.kill()
    proc.wait(5)
    if proc.stdout is not None:
        proc.stdout.close()


def start_monitor(state_dir: Path, connect: str, *extra: str) -> tuple[subprocess.Popen, JsonLines]:
    """``mpm monitor`` as a real process; returns it once its readiness line is out."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    from tests.zenoh_helpers import free_endpoint

    # It listens too: peers reach each other directly (a router does not relay between
    # peers), so `mpm status` and other processes connected to the hub find it.
    cmd = [sys.executable, "-m", "monitor.cli", "monitor", "--state-dir", str(state_dir)]
    proc = subprocess.Popen(
        [*cmd, "--connect", connect, "--listen", free_endpoint(), *extra],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert proc.stdout is not None
    lines = JsonLines(proc.stdout)
    try:
        lines.wait(lambda i: i.get("event") == "ready", timeout=30)
    except BaseException:  # never leave a monitor behind a failed start
        proc.kill()
        proc.wait()
        proc.stdout.close()
        raise
    return proc, lines
