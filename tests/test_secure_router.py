"""The shipped router configurations enforce TLS, mTLS, user/password and the ACL.

A router-mode Python session loads a copy of ``deploy/zenoh/site-router.json5`` (test
certificates, credentials and a free port substituted in) and real client sessions
connect to it on 127.0.0.1.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from monitor.operations.certs import make_test_certs
from tests.secure_zenoh import (
    NAMES,
    ZENOH_DIR,
    Inbox,
    client_config,
    fence_queryable,
    free_port,
    puts_then_fence,
    puts_then_query_fence,
    router,
    router_copy,
    sessions,
    wait_route,
    write_credentials,
)


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    """A secured site router (standalone: its central link removed)."""
    tmp = tmp_path_factory.mktemp("site")
    certs = tmp / "certs"
    make_test_certs(certs, names=NAMES)
    creds = write_credentials(tmp / "credentials.txt")
    port = free_port()
    path = router_copy(
        ZENOH_DIR / "site-router.json5", tmp / "site.json5", certs, creds, port, "router.site-a"
    )
    text = path.read_text().replace('"tls/central.example.org:7447"', "")
    path.write_text(text)
    with router(path):
        yield f"tls/localhost:{port}", certs


def _client(site: tuple[str, Path], name: str, **kw: object) -> zenoh.Config:
    endpoint, certs = site
    return client_config(endpoint, certs, name, user=name, **kw)  # type: ignore[arg-type]


def test_connect_requires_certificate_and_password(site: tuple[str, Path]) -> None:
    endpoint, certs = site
    with sessions(_client(site, "viewer")) as (ok,):
        assert ok.info.routers_zid(), "mTLS client with the right password must connect"
    refused = {
        "no client certificate": client_config(
            endpoint, certs, None, user="viewer", timeout_ms=800
        ),
        "wrong password": _client(site, "viewer", password="not-the-password", timeout_ms=800),
        "no credentials": client_config(endpoint, certs, "viewer", timeout_ms=800),
        "plain tcp": client_config(endpoint.replace("tls/", "tcp/"), timeout_ms=800),
    }
    for why, cfg in refused.items():
        with pytest.raises(zenoh.ZError):
            zenoh.open(cfg).close()
            pytest.fail(f"{why}: connected")


def test_controller_publishes_only_its_own_plant(site: tuple[str, Path]) -> None:
    inbox = Inbox()
    with sessions(_client(site, "monitor-1"), _client(site, "controller.mill")) as (mon, ctl):
        mon.declare_subscriber("mpm/**", inbox)
        wait_route(ctl, inbox, "mpm/mill/cv/PSE")
        arrived = puts_then_fence(
            ctl,
            inbox,
            [
                ("mpm/mill/mv/CFF", "1"),
                ("mpm/mill/sp/LOAD", "1"),
                ("mpm/mill/model", "m"),
                ("mpm/mill/model/events", "e"),
                ("mpm/mill/model/approved", "forged"),
                ("mpm/mill/monitor/verdict", "forged"),
                ("mpm/ball/cv/PSE", "other plant"),
                ("mpm/mill/other", "x"),
            ],
            fence="mpm/mill/cv/PSE",
        )
    assert arrived == {
        "mpm/mill/mv/CFF",
        "mpm/mill/sp/LOAD",
        "mpm/mill/model",
        "mpm/mill/model/events",
    }


def test_monitor_publishes_only_monitor_keys(site: tuple[str, Path]) -> None:
    inbox = Inbox()
    with sessions(_client(site, "monitor-2"), _client(site, "monitor-1")) as (obs, mon):
        obs.declare_subscriber("mpm/**", inbox)
        wait_route(mon, inbox, "mpm/mill/monitor/verdict")
        arrived = puts_then_fence(
            mon,
            inbox,
            [
                ("mpm/mill/monitor/proposal", "p"),
                ("mpm/ball/monitor/event", "e"),
                ("mpm/mill/mv/CFF", "forged"),
                ("mpm/mill/model", "forged"),
                ("mpm/mill/model/approved", "forged"),
            ],
            fence="mpm/mill/monitor/verdict",
        )
    assert arrived == {"mpm/mill/monitor/proposal", "mpm/ball/monitor/event"}


def test_only_the_approver_identity_puts_approved(site: tuple[str, Path]) -> None:
    endpoint, certs = site
    inbox, at_controller = Inbox(), Inbox()
    with sessions(
        _client(site, "monitor-1"),
        _client(site, "controller.mill"),
        _client(site, "viewer"),
        # the approver's user name with another identity's certificate
        client_config(endpoint, certs, "viewer", user="approver"),
        # a valid certificate and password that no ACL subject names
        _client(site, "stranger"),
        _client(site, "approver"),
    ) as (obs, ctl, viewer, mixed, stranger, approver):
        obs.declare_subscriber("mpm/**", inbox)
        ctl.declare_subscriber("mpm/mill/model/approved", at_controller)
        fence_queryable(obs, inbox, "mpm/mill/monitor/fence")
        forged = [("mpm/mill/model/approved", "forged"), ("mpm/mill/mv/CFF", "forged")]
        # A viewer may query: its query after the forged puts is the fence.
        assert puts_then_query_fence(viewer, inbox, forged, "mpm/mill/monitor/fence") == set()
        # Identities in no subject may not even query: their puts go first and the
        # approver's traffic after them is the (weaker, unordered) fence.
        for forger in (mixed, stranger):
            for key, value in forged:
                forger.put(key, value)
        wait_route(approver, inbox, "mpm/mill/model/approved")
        assert at_controller.wait_for(lambda items: len(items) > 0, 10.0)
        arrived = puts_then_fence(
            approver,
            inbox,
            [("mpm/mill/mv/CFF", "forged"), ("mpm/mill/model/approved", "real")],
            fence="mpm/mill/model/approved",
        )
        assert arrived == {"mpm/mill/model/approved"}
        assert at_controller.wait_for(
            lambda items: (
                (items[-1][0], items[-1][1][:6]) == ("mpm/mill/model/approved", b"fence-")
            ),
            10.0,
        )
        got = {v for _, v in inbox.items} | {v for _, v in at_controller.items}
        assert b"forged" not in got
        assert b"real" in {v for _, v in at_controller.items}


def test_queryable_and_liveliness_pass_the_acl(site: tuple[str, Path]) -> None:
    seen = threading.Event()
    with sessions(_client(site, "controller.mill"), _client(site, "monitor-1")) as (ctl, mon):

        def answer(query: zenoh.Query) -> None:
            query.reply(query.key_expr, b"model-v1")

        ctl.declare_queryable("mpm/mill/model", answer)
        token = ctl.liveliness().declare_token("mpm/mill/alive/controller")
        mon.liveliness().declare_subscriber("mpm/*/alive/**", lambda s: seen.set(), history=True)
        assert seen.wait(10.0), "the monitor never saw the controller's liveliness token"
        replies = [r.ok.payload.to_bytes() for r in mon.get("mpm/mill/model", timeout=5.0) if r.ok]
        assert replies == [b"model-v1"]
        token.undeclare()
