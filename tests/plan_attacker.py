"""A plan forger as its own process with its own Zenoh session (not a test module).

``python -m tests.plan_attacker ENDPOINT VERSION``: connects to ``ENDPOINT`` on loopback
(multicast off), and on ``mpm/mill/plan/approved`` puts an unsigned plan bundle and one
signed with keys of its own (made in memory, never trusted by the site) as both
monitor and approver, each a LOAD step to the limit. One JSON line per put.
"""

from __future__ import annotations

import json
import sys
import time

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from monitor.wire.signing import Signer
from monitor.wire.transport import ZenohSettings, open_session
from tests.plan_helpers import genuine_bundle, step_plan

TIMEOUT_S = 30.0


def main(endpoint: str, version: int) -> int:
    plan = step_plan(version=version, load=0.30, margin=0.0, plan_id="mill-plan-forged")
    own_monitor = Signer(Ed25519PrivateKey.generate(), "monitor", "attacker")
    own_approver = Signer(Ed25519PrivateKey.generate(), "approval", "attacker")
    forgeries = {
        "unsigned": json.dumps({"schema": 1, "plan": plan.as_dict(), "approval": {}}).encode(),
        "own keys": genuine_bundle(plan, own_monitor, own_approver),
    }
    with open_session(ZenohSettings(connect=(endpoint,))) as session:
        pub = session.declare_publisher("mpm/mill/plan/approved")
        end = time.monotonic() + TIMEOUT_S
        while not pub.matching_status.matching:
            if time.monotonic() > end:
                print(json.dumps({"error": "no controller on the plan key"}), flush=True)
                return 1
            time.sleep(0.01)
        for name, raw in forgeries.items():
            pub.put(raw)
            print(json.dumps({"put": name, "bytes": len(raw)}), flush=True)
        time.sleep(0.5)  # let the puts leave before the session closes
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], int(sys.argv[2])))
