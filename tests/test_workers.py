"""``-n auto`` counts a container's CPU quota, not only the host cores it may see."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.conftest import MAX_WORKERS, cgroup_cpus, pytest_xdist_auto_num_workers


@pytest.mark.parametrize(
    ("text", "cpus"),
    [
        ("max 100000\n", None),
        ("200000 100000\n", 2),
        ("150000 100000\n", 2),
        ("50000 100000", 1),
        ("garbage\n", None),
        ("100000 0\n", None),
    ],
)
def test_cgroup_quota_in_cpus(tmp_path: Path, text: str, cpus: int | None) -> None:
    path = tmp_path / "cpu.max"
    path.write_text(text)
    assert cgroup_cpus(str(path)) == cpus


def test_no_cgroup_file_means_no_quota(tmp_path: Path) -> None:
    assert cgroup_cpus(str(tmp_path / "missing")) is None


def test_auto_workers_within_cores_and_cap(
    monkeypatch: pytest.MonkeyPatch, pytestconfig: pytest.Config
) -> None:
    monkeypatch.delenv("PYTEST_XDIST_AUTO_NUM_WORKERS", raising=False)
    workers = pytest_xdist_auto_num_workers(pytestconfig)
    assert workers is not None and 1 <= workers <= MAX_WORKERS
    assert workers <= len(os.sched_getaffinity(0))
    monkeypatch.setenv("PYTEST_XDIST_AUTO_NUM_WORKERS", "3")
    assert pytest_xdist_auto_num_workers(pytestconfig) is None  # xdist reads it then
