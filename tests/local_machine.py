"""``mpm`` processes on one machine's local bus (no endpoint flag), for the tests.

Each :class:`Machine` has its own local bus (``MPM_ZENOH_LOCAL_PORT`` set to a free
port in the children's environment) and state dir, so parallel test runs never meet.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

from monitor.wire.local_bus import LOCAL_PORT_ENV
from tests.zenoh_helpers import wait_for

PROPOSAL_BOUND_S = 120.0
"""A hang detector: the issue's target is 60 s (12-20 s measured alone; a loaded shared
machine, load average 15-19 on 2 cores, takes longer)."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Machine:
    """``mpm`` processes sharing one local bus and one state dir, reaped at the end."""

    def __init__(self, tmp: Path) -> None:
        self.port = free_port()
        self.state = tmp / "state"
        self.env = {
            **os.environ,
            LOCAL_PORT_ENV: str(self.port),
            "OPENBLAS_NUM_THREADS": "1",
            "OMP_NUM_THREADS": "1",
        }
        self.procs: list[subprocess.Popen[str]] = []

    def start(self, *args: str, output: bool = False) -> subprocess.Popen[str]:
        """``mpm ARGS`` in the background; ``output``: its stdout and stderr piped."""
        pipe = subprocess.PIPE if output else subprocess.DEVNULL
        proc = subprocess.Popen(
            [sys.executable, "-m", "monitor.cli", *args],
            stdout=pipe,
            stderr=pipe,
            text=True,
            env=self.env,
        )
        self.procs.append(proc)
        return proc

    def sim(self, plant: str = "mill") -> subprocess.Popen[str]:
        return self.start("sim", "gain-g21", "--speed", "300", "--plant", plant)

    def monitor(
        self, *extra: str, state: Path | None = None, output: bool = False
    ) -> subprocess.Popen[str]:
        return self.start("monitor", "--state-dir", str(state or self.state), *extra, output=output)

    def run(self, *args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "monitor.cli", *args],
            capture_output=True,
            text=True,
            env=self.env,
            timeout=60,
        )

    def proposals(self) -> list[dict[str, Any]]:
        if not self.state.exists():
            return []
        done = self.run("proposals", "--all", "--json", "--state-dir", str(self.state))
        assert done.returncode == 0, done.stderr
        rows: list[dict[str, Any]] = json.loads(done.stdout)
        return rows

    def wait_for_g21(self, plants: set[str]) -> list[dict[str, Any]]:
        """Every plant in ``plants`` has a g21 proposal (bounded wait)."""

        def found() -> bool:
            have = {p["plant"] for p in self.proposals() if p["flagged"] == ["g21"]}
            return plants <= have

        wait_for(found, timeout=PROPOSAL_BOUND_S, what=f"g21 proposals for {sorted(plants)}")
        return self.proposals()

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs:
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
            for stream in (proc.stdout, proc.stderr):
                if stream is not None:
                    stream.close()
