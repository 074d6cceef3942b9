"""``mpm demo --json`` as a real process: sim, monitor (and router) as separate processes.

The settling figures it must reproduce come from ``mpm study gain-g21`` run here
(the cached study fixture); the Rerun recording the monitor wrote is read back with
Rerun's own reader.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from rerun.chunk import RrdReader

PLANT_TIME = "plant_time"


def run_demo(tmp_path: Path, *extra: str) -> dict:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "RERUN": "on"}
    cmd = [sys.executable, "-m", "monitor.cli", "demo", "--json", "--state-dir", str(tmp_path)]
    proc = subprocess.run(
        [*cmd, *extra], capture_output=True, text=True, env=env, timeout=150, check=False
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "demo: monitor: proposal" in proc.stderr and "redesigned" in proc.stderr
    return json.loads(proc.stdout)


def events(path: Path, entity: str) -> list[tuple[float, str]]:
    """(plant time h, text) of every row of a text log in the file."""
    rows = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity:
            d = chunk.to_record_batch().to_pydict()
            for t, txt in zip(d[PLANT_TIME], d["TextLog:text"], strict=True):
                rows.append((t.total_seconds() / 3600, txt[0]))
    return sorted(rows)


def check_story(report: dict, study) -> None:
    runs = study("gain-g21").report["runs"]
    nominal, mismatch = runs["nominal"]["load_settling_h"], runs["mismatch"]["load_settling_h"]
    assert report["plant"] == "mill"
    assert report["detected"] == ["g21"]
    assert report["approved"] is True
    (name,) = report["proposal"]["elements"]
    assert name == "g21"
    g21 = report["proposal"]["elements"]["g21"]
    assert {"k", "a", "th", "se"} <= set(g21) and g21["se"]["k"] > 0
    assert g21["k"] > g21["before"]["k"]  # the plant's gain is 50% above the model's
    versions = report["model_versions"]
    assert [m["version"] for m in versions] == [1, 2]
    assert versions[1]["proposal_id"] == report["proposal"]["id"]
    settling = report["load_settling_h"]
    assert settling["before"] == pytest.approx(mismatch, abs=1e-12)
    assert settling["after"] is not None and abs(settling["after"] - nominal) <= 0.15 * nominal
    assert report["after_redesign_analyses"] >= 1
    assert report["after_redesign_flagged"] == []
    latency = report["detection_latency"]
    assert 0 < latency["plant_h"] <= 1.0 and latency["wall_s"] > 0
    assert 0 < report["wall_s"] < 90


def test_demo_detects_approves_redesigns_over_peers(tmp_path: Path, study) -> None:
    report = run_demo(tmp_path)
    check_story(report, study)
    assert report["transport"] == "peer"
    (rrd,) = report["rrd"]
    rows = events(Path(rrd), "/plants/mill/events")
    kinds = {text.split(":")[0]: t for t, text in reversed(rows)}  # first of each kind
    detected_h = report["detected_at_h"]
    redesign_h = report["model_versions"][1]["active_from_h"]
    assert kinds["detection"] == pytest.approx(detected_h)
    assert detected_h <= kinds["approval"] <= redesign_h
    assert kinds["redesign"] == pytest.approx(redesign_h)
    assert any(text.startswith("detection: sensitivity flags g21") for _, text in rows)


def test_demo_through_a_router(tmp_path: Path, study) -> None:
    report = run_demo(tmp_path, "--router")
    check_story(report, study)
    assert report["transport"] == "router"


def _children_of(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (Linux /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_demo_stops_its_children_when_interrupted(tmp_path: Path, signum: int) -> None:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "monitor.cli", "demo", "--state-dir", str(tmp_path)]
    proc = subprocess.Popen(
        cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env
    )
    lines: queue.Queue[str] = queue.Queue()
    assert proc.stderr is not None
    stream = proc.stderr
    reader = threading.Thread(target=lambda: [lines.put(x) for x in stream], daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 60
        while True:  # the monitor reports: both children run
            line = lines.get(timeout=max(deadline - time.monotonic(), 0.1))
            if line.startswith("demo: monitor:"):
                break
        children = _children_of(proc.pid)
        assert len(children) == 2
        proc.send_signal(signum)
        assert proc.wait(15) == 128 + signum  # 130 for Ctrl-C, 143 for SIGTERM
        assert not [pid for pid in children if Path(f"/proc/{pid}").exists()]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        reader.join(5)
        proc.stderr.close()
