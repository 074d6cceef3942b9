"""Only signed approvals of monitor-signed proposals steer the controller, in open mode and
through the secured site; only the controller's signed announcements move the monitor.

Real processes: ``mpm sim gain-g21`` (held after the LOAD step until a model is applied),
``mpm monitor`` with a real SQLite store, which files the g21 proposal, and an attacker
(``tests/attacker.py``) as its own process with its own Zenoh session. In open mode they
meet at a router-mode session on loopback; through the secured site (a trial site: mTLS,
passwords, access control) the attacker holds the approver's identity, or the
controller's for the forged announcement, the strongest an identity can do. Each attack
leaves the controller's model and the store as they were and is reported with its reason.
"""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
from collections.abc import Iterator
from contextlib import ExitStack, closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from monitor.config import load_config
from monitor.operations.keys import trust_for
from monitor.runtime.announcements import trusted_model
from monitor.store.database import DB_NAME
from monitor.wire.payload import ModelMessage
from monitor.wire.transport import ZenohSettings, open_session
from tests.secure_zenoh import MpmProcess, free_port

TIMEOUT_S = 120.0


@dataclass
class Stack:
    mode: str
    configs: dict[str, Path]  # role -> mpm.toml (controller, monitor, approver, forger...)
    approver_keys: Path
    state: Path
    sim: MpmProcess
    monitor: MpmProcess
    proposal: dict[str, Any]


def _open_configs(tmp: Path, endpoint: str) -> dict[str, Path]:
    toml = tmp / "mpm.toml"
    toml.write_text(f'[zenoh]\nmode = "client"\nconnect = ["{endpoint}"]\n')
    return dict.fromkeys(("controller", "monitor", "approver", "forger", "controller_id"), toml)


@pytest.fixture(scope="module", params=["open", "secure"])
def stack(request: pytest.FixtureRequest, tmp_path_factory: Any) -> Iterator[Stack]:
    tmp = tmp_path_factory.mktemp(request.param)
    with ExitStack() as es:
        if request.param == "open":
            endpoint = f"tcp/127.0.0.1:{free_port()}"
            es.enter_context(open_session(ZenohSettings(mode="router", listen=(endpoint,))))
            configs = _open_configs(tmp, endpoint)
            approver_keys = Path(os.environ["MPM_KEY_DIR"])
        else:
            from monitor.operations.trial_site import make_trial_site

            site = make_trial_site(tmp / "site", free_port())
            router = MpmProcess(es, "router", "--config", str(site.router_config))
            router.lines.wait("ready")
            c = site.configs
            configs = {
                "controller": c["controller.mill"],
                "monitor": c["monitor-1"],
                "approver": c["approver"],
                "forger": c["approver"],  # the approver's Zenoh identity, not its key
                "controller_id": c["controller.mill"],  # the controller's identity, ditto
            }
            approver_keys = site.directory / "keys" / "approver"
        state = tmp / "state"
        monitor = MpmProcess(
            es, "monitor", "--config", str(configs["monitor"]), "--state-dir", str(state)
        )
        monitor.lines.wait("ready")
        sim = MpmProcess(
            es, "sim", "gain-g21", "--plant", "mill", "--speed", "max", "--duration-h", "3",
            "--hold-at-h", "2", "--linger", "--wait-for-subscribers",
            "--config", str(configs["controller"]),
        )  # fmt: skip
        assert sim.lines.wait("ready", timeout=TIMEOUT_S)["model_version"] == 1
        proposal = monitor.lines.wait("proposal", timeout=TIMEOUT_S)
        assert proposal["flagged"] == ["g21"]
        sim.lines.wait("holding", timeout=TIMEOUT_S)  # no new samples: the store is still
        yield Stack(request.param, configs, approver_keys, state, sim, monitor, proposal)


def _store(state: Path) -> dict[str, Any]:
    """What a forgery must not change: proposals' states, the model versions seen."""
    uri = f"file:{state / DB_NAME}?mode=ro"
    with closing(sqlite3.connect(uri, uri=True)) as db:
        return {
            "proposals": db.execute(
                "SELECT id, state, applied_version FROM proposals ORDER BY id"
            ).fetchall(),
            "models": db.execute(
                "SELECT plant, version, proposal_id FROM model_versions ORDER BY version"
            ).fetchall(),
            "applied": db.execute(
                "SELECT proposal_id FROM decisions WHERE action IN ('applied', 'approve')"
            ).fetchall(),
        }


def _model(config: Path) -> ModelMessage:
    """The controller's model in force, verified as the monitor verifies it."""
    settings = load_config(config).zenoh
    with open_session(settings) as session:
        for _ in range(20):
            for r in session.get("mpm/mill/model", timeout=5.0):
                if r.ok is not None:
                    return trusted_model(r.ok.payload.to_bytes(), trust_for(settings), "mill")
    raise AssertionError("no model reply")


def _attack(config: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "tests.attacker", str(config), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _run_attack(config: Path, *args: str) -> str:
    proc = _attack(config, *args)
    out, err = proc.communicate(timeout=TIMEOUT_S)
    assert proc.returncode == 0, err[-2000:]
    return out


def _refusals(sim: MpmProcess, prefix: str, n: int) -> list[dict[str, Any]]:
    """The controller's refusals of proposal ids starting with ``prefix`` (``n`` awaited)."""
    for _ in range(n):
        sim.lines.next(
            lambda e: (
                e["event"] in ("applied", "refused")
                and str(e.get("proposal_id")).startswith(prefix)
            ),
            timeout=TIMEOUT_S,
        )
    return sim.lines.matching(
        lambda e: (
            e["event"] in ("applied", "refused") and str(e.get("proposal_id")).startswith(prefix)
        )
    )


def test_forged_x50_approvals_with_any_base_version_are_refused(stack: Stack) -> None:
    before = _store(stack.state)
    _run_attack(stack.configs["forger"], "forged-approval")
    decided = _refusals(stack.sim, "forged-", 8)
    assert len(decided) == 8 and all(e["event"] == "refused" for e in decided), decided
    assert all(e["reason"].startswith("signature:") for e in decided), decided
    unsigned = [e for e in decided if "unsigned" in e["proposal_id"]]
    assert all("not a signed approval bundle" in e["reason"] for e in unsigned)
    own = [e for e in decided if "own-key" in e["proposal_id"]]
    assert all("not trusted for proposal" in e["reason"] for e in own)
    assert _model(stack.configs["approver"]).version == 1
    assert _store(stack.state) == before


def test_an_approval_by_the_approver_key_over_an_unproposed_model_is_refused(
    stack: Stack,
) -> None:
    before = _store(stack.state)
    _run_attack(stack.configs["forger"], "unproposed", str(stack.approver_keys))
    decided = _refusals(stack.sim, "unproposed-", 2)
    assert [e["event"] for e in decided] == ["refused", "refused"], decided
    assert all("proposal:" in e["reason"] and "not trusted" in e["reason"] for e in decided)
    assert _model(stack.configs["approver"]).version == 1
    assert _store(stack.state) == before


def test_a_forged_model_announcement_leaves_the_store_and_the_monitor_alone(
    stack: Stack,
) -> None:
    before = _store(stack.state)
    pid = stack.proposal["id"]
    _run_attack(stack.configs["controller_id"], "forged-model", pid)
    seen = stack.monitor.lines.next(
        lambda e: e["event"] == "untrusted_message" and e["what"] == "model", timeout=TIMEOUT_S
    )
    assert "model" in seen["reason"]
    after = _store(stack.state)
    assert after == before
    assert (pid, "pending", None) in after["proposals"]
    assert [v for _, v, _ in after["models"]] == [1]


def test_a_replayed_approval_is_refused(stack: Stack) -> None:
    """The genuine approval (``mpm approve`` as the approver) is applied once; the same
    bytes put again by an eavesdropper are refused as a replay."""
    pid = stack.proposal["id"]
    spy = _attack(stack.configs["forger"], "replay")
    assert spy.stdout is not None
    assert '"listening"' in spy.stdout.readline()
    approve = subprocess.run(
        [sys.executable, "-m", "monitor.cli", "approve", pid, "--state-dir", str(stack.state),
         "--config", str(stack.configs["approver"]), "--confirm", "--timeout", "60"],
        capture_output=True, text=True, timeout=TIMEOUT_S, check=False,
    )  # fmt: skip
    assert approve.returncode == 0, approve.stderr
    _out, err = spy.communicate(timeout=TIMEOUT_S)
    assert spy.returncode == 0, err[-2000:]
    decided = _refusals(stack.sim, pid, 2)
    assert [e["event"] for e in decided] == ["applied", "refused"], decided
    assert decided[1]["reason"].startswith("replay:")
    model = _model(stack.configs["approver"])
    assert (model.version, model.proposal_id) == (2, pid)
    stack.monitor.lines.wait(
        lambda e: e["event"] == "controller_refused" and e["proposal_id"] == pid,
        timeout=TIMEOUT_S,
    )
    store = _store(stack.state)
    assert [v for _, v, _ in store["models"]] == [1, 2]
    assert (pid, "applied", 2) in store["proposals"]
