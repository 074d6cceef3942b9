"""An attacker as its own process with its own Zenoh session (not a test module).

``python -m tests.attacker CONFIG ACTION [ARGS]``: joins the bus with the ``[zenoh]``
table of ``CONFIG`` (an identity of the secured site, or loopback endpoints in open
mode), signs with a key of its own made in memory (never one the site trusts) unless
told to use a stolen one, puts its forgeries and prints one JSON line per put. Actions:

* ``forged-approval``: x50 gains on every element, base versions 0..3, unsigned and
  signed with its own key as both monitor and approver.
* ``unproposed KEY_DIR``: an x1.2 approval signed with the genuine approver key of
  ``KEY_DIR`` over a proposal no trusted monitor signed (its own key; the approver key).
* ``replay``: waits for the next approval bundle on the bus, then for the controller's
  applied event, and puts the same bytes again.
* ``forged-model PROPOSAL_ID``: a model announcement one version ahead naming a pending
  proposal, unsigned and signed with its own key.
"""

from __future__ import annotations

import base64
import json
import queue
import sys
import time
from pathlib import Path

import msgspec
import zenoh

from monitor.config import load_config
from monitor.operations.keys import load_signer
from monitor.wire import payload as pl
from monitor.wire.approvals import bundle, sign_approval
from monitor.wire.signing import Signer, seal
from monitor.wire.transport import Keys, keys, open_session
from sim.model import paper_model
from sim.model_messages import model_message_from_matrix
from sim.operating_point import PAPER_OPERATING_POINT as OP

TIMEOUT_S = 60.0


def _say(**fields: object) -> None:
    print(json.dumps(fields), flush=True)


def _body(raw: bytes) -> bytes:
    """An envelope's body, not verified (an attacker reads what it likes)."""
    return base64.b64decode(json.loads(raw)["body"])


def _model(session: zenoh.Session, k: Keys) -> pl.ModelMessage:
    """The controller's model in force (also the fence after a put: answered in order)."""
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        for r in session.get(k.model, timeout=5.0):
            if r.ok is not None:
                return pl.decode_model(_body(r.ok.payload.to_bytes()))
    raise SystemExit("no model reply")


def _publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    deadline = time.monotonic() + TIMEOUT_S
    while not pub.matching_status.matching:  # type: ignore[attr-defined]
        if time.monotonic() > deadline:
            raise SystemExit(f"nobody subscribes to {key}")
        time.sleep(0.02)
    return pub


def _own(role: str) -> Signer:
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    return Signer(Ed25519PrivateKey.generate(), role, f"forger-{role}")


def _proposal(base: pl.ModelMessage, pid: str, factor: float, base_version: int) -> bytes:
    elements = {n: {"k": e.k * factor, "a": e.a, "th": e.th} for n, e in base.elements.items()}
    return json.dumps(
        {
            "schema": 1,
            "plant": base.plant,
            "proposal_id": pid,
            "base_version": base_version,
            "elements": elements,
            "evidence_sha256": "f" * 64,
            "window": [0, 1],
            "signed_at": time.time(),
        }
    ).encode()


def _signed(body: bytes, monitor: Signer, approver: Signer) -> bytes:
    approval = sign_approval(approver, body, approver="forger")
    return bundle(seal("proposal", body, monitor), approval)


def main(argv: list[str]) -> int:
    config, action, *rest = argv
    settings = load_config(config).zenoh
    k = keys(settings.prefix, "mill")
    with open_session(settings) as session:
        if action == "forged-model":
            # The controller's identity may announce but not query: the nominal model is
            # what it runs (version 1) in these tests.
            forged = msgspec.structs.replace(
                model_message_from_matrix(paper_model(), OP, plant="mill"),
                version=2,
                proposal_id=rest[0],
                approver="forger",
            )
            raw = pl.encode_model(forged)
            pub = _publisher(session, k.model)
            pub.put(raw)
            pub.put(seal("model", raw, _own("controller")))
            _say(put=["forged-model-unsigned", "forged-model-own-key"])
            return 0
        base = _model(session, k)
        if action == "forged-approval":
            pub = _publisher(session, k.approved)
            for v in range(4):
                unsigned = pl.ApprovedModel(
                    schema=1,
                    plant="mill",
                    proposal_id=f"forged-unsigned-v{v}",
                    approver="forger",
                    base_version=v,
                    elements={
                        n: msgspec.structs.replace(e, k=e.k * 50) for n, e in base.elements.items()
                    },
                )
                pub.put(msgspec.json.encode(unsigned))  # no checks: a forger skips them
                body = _proposal(base, f"forged-own-key-v{v}", 50.0, v)
                pub.put(_signed(body, _own("monitor"), _own("approval")))
                _say(put=[f"forged-unsigned-v{v}", f"forged-own-key-v{v}"])
        elif action == "unproposed":
            approver = load_signer(Path(rest[0]), "approval")
            pub = _publisher(session, k.approved)
            body = _proposal(base, "unproposed-1", 1.2, base.version)
            pub.put(_signed(body, _own("monitor"), approver))
            # the approver key passed off as a monitor key too (a role it does not have)
            body = _proposal(base, "unproposed-2", 1.2, base.version)
            wrong_role = Signer(approver.key, "monitor", "approver-as-monitor")
            pub.put(_signed(body, wrong_role, approver))
            _say(put=["unproposed-1", "unproposed-2"])
        elif action == "replay":
            heard: queue.Queue[bytes] = queue.Queue()
            events: queue.Queue[bytes] = queue.Queue()
            sub = session.declare_subscriber(k.approved, lambda s: heard.put(s.payload.to_bytes()))
            ev = session.declare_subscriber(k.events, lambda s: events.put(s.payload.to_bytes()))
            _say(listening=True)
            raw = heard.get(timeout=TIMEOUT_S)
            while pl.decode_event(_body(events.get(timeout=TIMEOUT_S))).kind != "applied":
                pass
            pub = _publisher(session, k.approved)
            pub.put(raw)
            _say(put=["replay"], bytes=len(raw))
            sub.undeclare()
            ev.undeclare()
        else:
            raise SystemExit(f"unknown action {action!r}")
        _model(session, k)  # fence: the controller has handled everything put before
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
