"""The compose trial site as real processes: router, plant, monitor and the approver, over mTLS.

The shipped ``deploy/compose`` files (site router, ``sim.toml``, ``monitor.toml``,
``approver.toml``, credentials) with test certificates and a free port substituted in:
``mpm router`` serves them, ``mpm sim gain-g21`` streams as ``controller.mill``,
``mpm monitor`` (``monitor-1``) detects g21 and files a proposal, the monitor's attempt
to approve it itself is dropped by the router, and ``mpm approve`` run as ``approver``
gets the controller redesigned.
"""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from collections.abc import Iterator
from contextlib import ExitStack, closing
from pathlib import Path
from typing import Any

import pytest

from monitor.operations.certs import make_test_certs
from monitor.store.database import DB_NAME
from monitor.wire.payload import decode_model
from tests.secure_zenoh import MpmProcess, client_config, free_port, sessions
from tests.signing_helpers import opened

ROOT = Path(__file__).resolve().parent.parent
COMPOSE = ROOT / "deploy" / "compose"


def _site_copy(src: Path, dest: Path, certs: Path, port: int) -> Path:
    text = src.read_text()
    text = text.replace("/etc/mpm/site/credentials.txt", str(COMPOSE / "credentials.txt"))
    text = text.replace("/etc/mpm/certs", str(certs))
    text = text.replace("tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}")
    text = text.replace("tls/router:7447", f"tls/localhost:{port}")
    dest.write_text(text)
    return dest


@pytest.fixture()
def site(tmp_path: Path) -> Iterator[dict[str, Any]]:
    certs = tmp_path / "certs"
    make_test_certs(certs, hosts=("localhost", "127.0.0.1"))
    port = free_port()
    files = {
        name: _site_copy(COMPOSE / name, tmp_path / name, certs, port)
        for name in ("site-router.json5", "sim.toml", "monitor.toml", "approver.toml")
    }
    password = (COMPOSE / "credentials.txt").read_text().split("router.site-a:")[1].split()[0]
    with ExitStack() as stack:
        router = MpmProcess(
            stack,
            "router",
            "--config",
            str(files["site-router.json5"]),
            "--cfg",
            f'transport/auth/usrpwd/password:"{password}"',
        )
        assert router.lines.wait("ready")["access_control"] is True
        yield {
            "stack": stack,
            "files": files,
            "state": tmp_path / "state",
            "tmp": tmp_path,
            "certs": certs,
            "endpoint": f"tls/localhost:{port}",
        }


def test_secured_site_detects_and_only_the_approver_redesigns(site: dict[str, Any]) -> None:
    files, stack, state = site["files"], site["stack"], site["state"]
    monitor = MpmProcess(
        stack, "monitor", "--config", str(files["monitor.toml"]), "--state-dir", str(state)
    )
    monitor.lines.wait("ready")
    sim = MpmProcess(
        stack,
        "sim",
        "gain-g21",
        "--plant",
        "mill",
        "--speed",
        "max",
        "--duration-h",
        "2",
        "--linger",
        "--wait-for-subscribers",
        "--config",
        str(files["sim.toml"]),
    )
    assert sim.lines.wait("ready")["model_version"] == 1
    proposal = monitor.lines.wait("proposal", timeout=60.0)
    assert proposal["flagged"] == ["g21"]
    pid = proposal["id"]
    # The monitor's identity approving (from a snapshot of the store, so the real one
    # stays pending): the gate publishes, the router drops the put.
    forged_state = site["tmp"] / "forged-state"
    forged_state.mkdir()
    with (
        closing(sqlite3.connect(state / DB_NAME)) as src,
        closing(sqlite3.connect(forged_state / DB_NAME)) as dst,
    ):
        src.backup(dst)
    forged = _approve(pid, files["monitor.toml"], forged_state, "--timeout", "3")
    assert forged.returncode == 1 and "no answer from the controller" in forged.stderr
    ok = _approve(pid, files["approver.toml"], state)
    assert ok.returncode == 0, ok.stderr
    assert "controller: applied (version 2)" in ok.stdout
    applied = sim.lines.wait("applied", timeout=30.0)
    assert applied["proposal_id"] == pid and applied["version"] == 2
    seen = monitor.lines.wait("controller_applied", timeout=30.0)
    assert seen["proposal_id"] == pid
    # had the forged approval arrived, it would have been applied first (approver
    # "monitor-1", the forger's Zenoh user) and the genuine one refused as stale
    assert [e["event"] for e in sim.lines.matching() if e["event"] in ("applied", "refused")] == [
        "applied"
    ]
    creds = dict(x.split(":", 1) for x in (COMPOSE / "credentials.txt").read_text().split())
    viewer = client_config(site["endpoint"], site["certs"], "viewer", "viewer", creds["viewer"])
    with sessions(viewer) as (v,):
        replies = [r.ok for r in v.get("mpm/mill/model", timeout=10.0) if r.ok is not None]
    model = decode_model(opened("model", replies[0].payload.to_bytes()))
    assert (model.version, model.proposal_id, model.approver) == (2, pid, "approver")


def _approve(pid: str, config: Path, state: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    """``mpm approve --confirm``: waits for the controller's answer (exit 1 without one)."""
    argv = ["approve", pid, "--config", str(config), "--state-dir", str(state), "--confirm"]
    argv += extra
    run = subprocess.run(
        [sys.executable, "-m", "monitor.cli", *argv, "--note", "secure site test"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    return run
