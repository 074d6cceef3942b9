"""``mpm demo --secure``: the whole story through a secured router (mTLS, passwords, ACL).

The simulator, the monitor and the demo's subscriber connect with their own test
identities; the monitor may not approve, so the approval goes through ``mpm approve``
as the ``approver`` identity. The figures are those of the unsecured demo.
"""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

from tests.test_demo import check_story, run_demo


def test_demo_through_a_secured_router(tmp_path: Path, study) -> None:
    report = run_demo(tmp_path, "--secure")
    check_story(report, study)
    assert report["transport"] == "secure-router"
    site = Path(report["state_dir"]) / "site"
    router = zenoh.Config.from_file(str(site / "router.json5"))
    acl = json.loads(router.get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert json.loads(router.get_json("transport/link/tls/enable_mtls")) is True
    # the monitor ran without --auto-approve; the approval came from the approver identity
    assert report["model_versions"][1]["proposal_id"] == report["proposal"]["id"]
