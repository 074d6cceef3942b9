"""A forged approval never changes the controller's model (``mpm sim`` behind a secured router).

The site router (the shipped ``site-router.json5`` with test certificates) runs in this
process; ``mpm sim`` runs as a real process with the controller's identity. Forgeries:
the right key from identities that are not approvers (their puts are dropped by the
router), and, from the approver identity itself, signed approvals with a stale base
version, for another plant, and a replay of an approval already applied. Only the one
genuine approval is applied, once.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from monitor.demo.json_lines import JsonLines
from monitor.operations.certs import make_test_certs
from monitor.wire.payload import (
    SCHEMA_VERSION,
    ApprovedModel,
    ElementParams,
    ModelMessage,
    decode_model,
)
from tests.secure_zenoh import (
    NAMES,
    PASSWORD,
    ZENOH_DIR,
    client_config,
    free_port,
    router,
    router_copy,
    sessions,
    write_credentials,
)
from tests.signing_helpers import opened, signed_bundle

MODEL_KEY = "mpm/mill/model"
APPROVED_KEY = "mpm/mill/model/approved"


@pytest.fixture()
def secured_sim(tmp_path: Path) -> Iterator[tuple[str, Path, JsonLines]]:
    certs = tmp_path / "certs"
    make_test_certs(certs, names=NAMES)
    creds = write_credentials(tmp_path / "credentials.txt")
    port = free_port()
    path = router_copy(
        ZENOH_DIR / "site-router.json5",
        tmp_path / "site.json5",
        certs,
        creds,
        port,
        "router.site-a",
    )
    path.write_text(path.read_text().replace('"tls/central.example.org:7447"', ""))
    endpoint = f"tls/localhost:{port}"
    sim_toml = tmp_path / "sim.toml"
    sim_toml.write_text(
        "[zenoh]\n"
        'mode = "client"\n'
        f'connect = ["{endpoint}"]\n'
        f'root_ca = "{certs / "ca.pem"}"\n'
        f'cert = "{certs / "controller.mill.pem"}"\n'
        f'key = "{certs / "controller.mill.key"}"\n'
        "mtls = true\n"
        'user = "controller.mill"\n'
        f'password = "{PASSWORD["controller.mill"]}"\n'
    )
    with router(path):
        cmd = [sys.executable, "-m", "monitor.cli", "sim", "nominal", "--plant", "mill"]
        cmd += ["--speed", "max", "--duration-h", "0.2", "--linger", "--config", str(sim_toml)]
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, bufsize=1
        )
        try:
            lines = JsonLines(proc.stdout)
            assert lines.wait("ready")["model_version"] == 1
            yield endpoint, certs, lines
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
                assert proc.stdout is not None
                proc.stdout.close()


def _model(session: zenoh.Session) -> ModelMessage:
    """The controller's model, asked through the router (answers after earlier puts)."""
    for _ in range(50):
        replies = [r.ok for r in session.get(MODEL_KEY, timeout=5.0) if r.ok is not None]
        if replies:
            return decode_model(opened("model", replies[0].payload.to_bytes()))
    raise AssertionError("the controller never answered its model query")


def _approval(base: ModelMessage, proposal_id: str, **over: Any) -> bytes:
    elements = dict(base.elements)
    g = elements["g21"]
    elements["g21"] = ElementParams(k=g.k * 1.2, a=g.a, th=g.th)
    fields: dict[str, Any] = {
        "schema": SCHEMA_VERSION,
        "plant": "mill",
        "proposal_id": proposal_id,
        "approver": "approver",
        "base_version": base.version,
        "elements": elements,
        "note": "test",
    }
    return signed_bundle(ApprovedModel(**(fields | over)))


def test_forged_approvals_never_change_the_model(
    secured_sim: tuple[str, Path, JsonLines],
) -> None:
    endpoint, certs, sim = secured_sim

    def cli(name: str, user: str | None = None) -> zenoh.Config:
        return client_config(endpoint, certs, name, user=user or name)

    with sessions(
        cli("viewer"), cli("monitor-1"), cli("stranger"), cli("viewer", "approver"), cli("approver")
    ) as (viewer, monitor, stranger, mixed, approver):
        base = _model(viewer)
        assert base.version == 1 and base.proposal_id is None
        # Right key, wrong identity: the router drops the put. The forger's own model
        # query after it is the fence (the controller handles its inbox in order).
        for forger, pid in ((viewer, "forged-viewer"), (monitor, "forged-monitor")):
            forger.put(APPROVED_KEY, _approval(base, pid))
            after = _model(forger)
            assert after.version == 1 and after.proposal_id is None, pid
        for forger, pid in ((stranger, "forged-stranger"), (mixed, "forged-mixed")):
            forger.put(APPROVED_KEY, _approval(base, pid))  # no fence: checked at the end
        # The approver identity, but a model computed against another version, or another
        # plant's approval: refused and reported.
        approver.put(APPROVED_KEY, _approval(base, "stale-1", base_version=base.version + 1))
        refused = sim.next("refused")
        assert refused["proposal_id"] == "stale-1" and refused["reason"].startswith("stale")
        approver.put(APPROVED_KEY, _approval(base, "other-plant", plant="ball"))
        refused = sim.next("refused")
        assert refused["proposal_id"] == "other-plant"
        assert refused["reason"].startswith("wrong_plant")
        assert _model(viewer).version == 1
        # The genuine approval is applied once; replaying it afterwards is refused.
        approver.put(APPROVED_KEY, _approval(base, "real-1"))
        applied = sim.next("applied")
        assert applied["proposal_id"] == "real-1" and applied["version"] == 2
        approver.put(APPROVED_KEY, _approval(base, "real-1"))
        refused = sim.next("refused")
        assert refused["proposal_id"] == "real-1" and refused["reason"].startswith("replay")
        final = _model(viewer)
        assert final.version == 2 and final.proposal_id == "real-1"
        assert final.elements["g21"].k == pytest.approx(base.elements["g21"].k * 1.2)
    seen = sim.matching()  # everything the controller said, also after the last wait
    decisions = [e for e in seen if e["event"] in ("applied", "refused")]
    assert [e["proposal_id"] for e in decisions] == ["stale-1", "other-plant", "real-1", "real-1"]
    assert not any(str(e.get("proposal_id", "")).startswith("forged") for e in seen)
