"""Run ``mpm sim`` as a real process and wait on its JSON lines (bounded waits only)."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from monitor.config import Config
from sim.closed_loop import Trajectory, run_closed_loop, sample_times
from sim.model import paper_model
from sim.mpc import MPC
from sim.operating_point import PAPER_OPERATING_POINT as OP
from sim.plant import LinearPlant
from sim.scenario import SetpointChange, load_scenario
from sim.scenario_signals import ScenarioSignals


def offline_run(
    scenario_name: str,
    config: Config,
    n: int,
    seed: int,
    extra: Sequence[SetpointChange] = (),
) -> tuple[Trajectory, MPC]:
    """The offline closed loop of the same plant, controller, noise and set-points."""
    scenario = load_scenario(scenario_name)
    full = replace(scenario, setpoints=scenario.setpoints + tuple(extra))
    T = paper_model().sample_time_h
    noise, dist = ScenarioSignals(full, seed, T).next(n)
    t = sample_times(n * T, T)
    plant = LinearPlant(full.plant_model(paper_model()), OP, noise, dist)
    mpc = MPC(paper_model(), config.controller, OP)
    return run_closed_loop(plant, mpc, full.setpoint_schedule(OP.y0, t), t), mpc


EXIT_BOUND_S = 15.0  # process exit and readiness waits: generous, a loaded machine is slow


class SimProcess:
    """``mpm sim ARGS`` in a subprocess; its stdout JSON lines arrive on a queue."""

    def __init__(self, *args: str) -> None:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "monitor.cli", "sim", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        self.lines: queue.Queue[dict[str, Any]] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(json.loads(line))

    def wait_event(self, event: str, timeout: float = 30.0) -> dict[str, Any]:
        """The next line whose ``event`` is ``event`` (earlier lines are dropped)."""
        end = time.monotonic() + timeout
        while True:
            remaining = end - time.monotonic()
            if self.proc.poll() is not None:
                self._reader.join(timeout=5)  # the lines it wrote before exiting
            if remaining <= 0 or (self.proc.poll() is not None and self.lines.empty()):
                err = self.proc.stderr.read() if self.proc.poll() is not None else ""  # type: ignore[union-attr]
                raise TimeoutError(f"no {event!r} line from mpm sim (stderr: {err[-2000:]})")
            try:
                line = self.lines.get(timeout=min(remaining, 0.2))
            except queue.Empty:
                continue
            if line.get("event") == event:
                return line

    def terminate(self, timeout: float = EXIT_BOUND_S) -> tuple[int, dict[str, Any]]:
        """SIGTERM; the exit code and the ``stopped`` line (its ``shutdown_s`` is the
        program's own signal-to-closed time; the process exit gets a generous bound)."""
        return self.stop(signal.SIGTERM, timeout)

    def stop(self, sig: int, timeout: float = EXIT_BOUND_S) -> tuple[int, dict[str, Any]]:
        self.proc.send_signal(sig)
        code = self.proc.wait(timeout=timeout)
        return code, self.wait_event("stopped", timeout=timeout)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()
