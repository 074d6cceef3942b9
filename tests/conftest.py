"""Shared fixtures: the packaged configuration and cached study results.

Studies are deterministic for a given scenario, seed and noise scale, so the
session cache only saves time; every test still reads the figures it asserts on.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

import pytest

os.environ.setdefault("RERUN", "off")
# Every process a test starts signs and verifies with the keys of one directory made for
# the test run (not the user's own keys; see monitor/operations/keys.py).
if "MPM_KEY_DIR" not in os.environ:
    import tempfile

    os.environ["MPM_KEY_DIR"] = tempfile.mkdtemp(prefix="mpm-test-keys-")

from monitor.config import Config, load_config
from monitor.study import StudyResult, run_study
from monitor.threads import limit_threads
from sim.scenario import load_scenario
from tests.run_seeds import SESSION_SEED

# Fixtures shared by several test files (pytest finds them by name in any test module).
pytest_plugins = ["tests.plugin_fixtures", "tests.updater_fixtures"]


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# A process given no endpoint joins the machine's local bus (monitor/wire/local_bus.py):
# each test worker gets a bus of its own, so test runs never meet each other or a
# user's live service on the machine.
os.environ["MPM_ZENOH_LOCAL_PORT"] = str(_free_port())

# Like the CLI: one BLAS/OpenMP thread unless MPM_BLAS_THREADS says otherwise (the
# suite is small dense problems; see monitor/threads.py).
limit_threads()


@pytest.fixture(scope="session")
def config() -> Config:
    """The packaged default configuration (``monitor/data/mpm.toml``)."""
    return load_config()


@pytest.fixture(scope="session")
def study(config: Config) -> Callable[..., StudyResult]:
    """``study(name, seed=None, noise_scale=1.0)``: a cached ``run_study`` result."""
    cache: dict[tuple[str, int | None, float], StudyResult] = {}

    def get(name: str, seed: int | None = None, noise_scale: float = 1.0) -> StudyResult:
        key = (name, seed, noise_scale)
        if key not in cache:
            cache[key] = run_study(load_scenario(name), config, seed=seed, noise_scale=noise_scale)
        return cache[key]

    return get


MAX_WORKERS = 8
"""Most pytest-xdist workers ``-n auto`` starts (each holds numpy, zenoh and rerun)."""


def cgroup_cpus(path: str = "/sys/fs/cgroup/cpu.max") -> int | None:
    """CPUs a cgroup v2 quota allows (``"200000 100000"``: 2), ``None`` without one."""
    try:
        quota, period = Path(path).read_text(encoding="ascii").split()[:2]
        return None if quota == "max" else max(1, math.ceil(int(quota) / int(period)))
    except (OSError, ValueError, ZeroDivisionError):  # no cgroup v2, or not a quota
        return None


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int | None:
    """``-n auto``: the CPUs this process may run on, within a container's CPU quota
    (affinity alone counts every host core there) and at most MAX_WORKERS;
    ``PYTEST_XDIST_AUTO_NUM_WORKERS`` still decides when set."""
    if "PYTEST_XDIST_AUTO_NUM_WORKERS" in os.environ:
        return None
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return min(cpus or 1, cgroup_cpus() or MAX_WORKERS, MAX_WORKERS)


def pytest_report_header() -> str:
    return f"random draws: MPM_TEST_SEED={SESSION_SEED}"


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> object:
    """Every failing test's report names the session's seed (a failure replays with it)."""
    report = yield
    if getattr(report, "failed", False):
        report.sections.append(("random draws", f"MPM_TEST_SEED={SESSION_SEED}"))
    return report
