"""The routers ``mpm demo --router`` and ``--secure`` run the story through.

A development-configuration router on a free loopback port, or a trial site with TEST
certificates and its secured router; with ``--secure`` the proposal is approved by
``mpm approve`` run as the site's ``approver`` identity (the monitor may not approve).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

from monitor.demo.children import Child, ChildError, free_endpoint
from monitor.demo.progress import say

__all__ = ["approve_as", "client_toml", "start_router", "start_secure_router"]


def client_toml(path: Path, router: str) -> Path:
    """A configuration file making an ``mpm`` child a client of ``router``."""
    path.write_text(f'[zenoh]\nmode = "client"\nconnect = ["{router}"]\n')
    return path


def start_router(state: Path, ready_s: float) -> tuple[Child, str]:
    """An ``mpm router`` from the development configuration on a free port, once ready."""
    from monitor.operations.router_config import render_json5, router_config

    endpoint = free_endpoint()
    cfg = state / "demo-router.json5"
    cfg.write_text(render_json5(router_config("dev", listen=[endpoint]), "mpm demo router (dev)"))
    router = Child("router", ["router", "--config", str(cfg)])
    router.wait(lambda i: i.get("event") == "ready", ready_s, "its ready line")
    return router, endpoint


def start_secure_router(directory: Path, plant: str, ready_s: float) -> tuple[Any, Child]:
    """A trial site with TEST certificates in ``directory`` and its router, once ready."""
    from monitor.operations.trial_site import make_trial_site

    port = int(free_endpoint().rsplit(":", 1)[1])
    site = make_trial_site(directory, port, plant=plant)
    say(f"trial site with TEST certificates in {directory}")
    router = Child("router", ["router", "--config", str(site.router_config)])
    router.wait(lambda i: i.get("event") == "ready", ready_s, "its ready line")
    return site, router


def approve_as(site: Any, proposal_id: str, state_dir: Path, timeout_s: float) -> dict[str, Any]:
    """``mpm approve`` as the approver identity (a child process, bounded)."""
    argv = ["approve", proposal_id, "--state-dir", str(state_dir)]
    argv += ["--config", str(site.configs["approver"]), "--note", "mpm demo --secure"]
    argv += ["--confirm", "--timeout", f"{timeout_s:g}"]
    try:
        run = subprocess.run(
            [sys.executable, "-m", "monitor.cli", *argv],
            capture_output=True,
            text=True,
            timeout=2 * timeout_s,
            check=False,
        )
    except subprocess.TimeoutExpired as err:
        raise ChildError(f"mpm approve {proposal_id}: no answer in {timeout_s:g} s") from err
    if run.returncode != 0:
        raise ChildError(f"mpm approve {proposal_id} failed: {run.stderr.strip()[-500:]}")
    say(f"approver: {run.stdout.strip()}")
    return {"event": "approved", "proposal_id": proposal_id, "by": "approver"}
