"""``mpm router`` and the shipped router files: lifecycle, checks, dev, TLS, two sites."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path

import pytest
import zenoh

from monitor.cli.main import main
from monitor.errors import ConfigError
from monitor.operations.certs import make_test_certs
from monitor.operations.router import load_router_config
from monitor.operations.router_config import render_json5, router_config
from tests.secure_zenoh import (
    NAMES,
    ZENOH_DIR,
    Inbox,
    client_config,
    free_port,
    puts_then_fence,
    router,
    router_copy,
    sessions,
    wait_route,
    write_credentials,
)


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("certs")
    make_test_certs(d, names=NAMES)
    return d


def test_shipped_files_are_the_generator_defaults() -> None:
    """deploy/zenoh/*.json5 are what `mpm router-config KIND` writes, so they stay in sync."""
    for kind in ("dev", "site", "central"):
        shipped = zenoh.Config.from_file(str(ZENOH_DIR / f"{kind}-router.json5"))
        fresh = zenoh.Config.from_json5(render_json5(router_config(kind), "x"))
        for key in ("mode", "listen", "connect", "transport", "access_control"):
            assert json.loads(shipped.get_json(key)) == json.loads(fresh.get_json(key)), key


def test_config_errors_name_file_and_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(ConfigError, match=r"site-router\.json5: transport/auth/usrpwd/password"):
        load_router_config(ZENOH_DIR / "site-router.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text("{mode: 'router', listen: ")
    with pytest.raises(ConfigError, match=r"bad\.json5: not a valid zenoh configuration"):
        load_router_config(bad)
    peer = tmp_path / "peer.json5"
    peer.write_text("{mode: 'peer'}")
    with pytest.raises(ConfigError, match=r'peer\.json5: mode: must be "router"'):
        load_router_config(peer)
    missing = tmp_path / "site.json5"
    missing.write_text((ZENOH_DIR / "site-router.json5").read_text().replace("CHANGE-ME", "x"))
    with pytest.raises(ConfigError, match="transport/link/tls/root_ca_certificate: no such file"):
        load_router_config(missing)
    assert main(["router", "--config", str(peer)]) == 2
    assert "peer.json5: mode" in capsys.readouterr().err


def test_mpm_router_process_ready_and_sigterm(tmp_path: Path) -> None:
    port = free_port()
    path = router_copy(
        ZENOH_DIR / "dev-router.json5", tmp_path / "dev.json5", tmp_path, tmp_path, port, "viewer"
    )
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "monitor.cli", "router", "--config", str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert proc.stdout is not None
        ready = json.loads(proc.stdout.readline())
        assert ready["event"] == "ready" and ready["listen"] == [f"tcp/127.0.0.1:{port}"]
        inbox = Inbox()
        endpoint = f"tcp/127.0.0.1:{port}"
        with sessions(client_config(endpoint), client_config(endpoint)) as (sub, pub):
            sub.declare_subscriber("mpm/**", inbox)
            wait_route(pub, inbox, "mpm/mill/cv/PSE")
            assert sub.info.routers_zid()[0] == pub.info.routers_zid()[0]
            assert str(sub.info.routers_zid()[0]) == ready["zid"]
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=5)
        assert proc.returncode == 0, err
        assert "router stopped" in err
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()


def test_server_auth_tls(tmp_path: Path, certs: Path) -> None:
    """TLS without client certificates: the site file with mTLS and the ACL turned off."""
    port = free_port()
    creds = write_credentials(tmp_path / "credentials.txt")
    path = router_copy(
        ZENOH_DIR / "site-router.json5", tmp_path / "s.json5", certs, creds, port, "router.site-a"
    )
    cfg = load_router_config(
        path,
        connect=[],
        overrides=["transport/link/tls/enable_mtls:false", "access_control/enabled:false"],
    )
    cfg.insert_json5("connect/endpoints", "[]")
    endpoint = f"tls/localhost:{port}"
    inbox = Inbox()
    r = zenoh.open(cfg)
    try:
        with sessions(
            client_config(endpoint, certs, None, user="viewer"),
            client_config(endpoint, certs, None, user="approver"),
        ) as (sub, pub):
            sub.declare_subscriber("mpm/**", inbox)
            wait_route(pub, inbox, "mpm/mill/cv/PSE")
        with pytest.raises(zenoh.ZError):  # the CA is still checked: no CA, no connection
            zenoh.open(client_config(endpoint, None, None, user="viewer", timeout_ms=800)).close()
    finally:
        r.close()


@pytest.fixture()
def two_sites(tmp_path: Path, certs: Path) -> Iterator[dict[str, str]]:
    """A central router and two site routers (two plants each) linked to it."""
    creds = write_credentials(tmp_path / "credentials.txt")
    cport, aport, bport = free_port(), free_port(), free_port()
    central = tmp_path / "central.json5"
    central.write_text(
        render_json5(
            router_config(
                "central",
                sites={"site-a": ["mill", "ball"], "site-b": ["rod", "sag"]},
                certs_dir=str(certs),
                credentials=str(creds),
                listen=[f"tls/127.0.0.1:{cport}"],
                password="pw-central",
            ),
            "test",
        )
    )
    paths = {"central": central}
    for site, plants, port in (
        ("site-a", ["mill", "ball"], aport),
        ("site-b", ["rod", "sag"], bport),
    ):
        p = tmp_path / f"{site}.json5"
        p.write_text(
            render_json5(
                router_config(
                    "site",
                    site=site,
                    plants=plants,
                    certs_dir=str(certs),
                    credentials=str(creds),
                    listen=[f"tls/127.0.0.1:{port}"],
                    central=[f"tls/localhost:{cport}"],
                    password=f"pw-{site}",
                ),
                "test",
            )
        )
        paths[site] = p
    with ExitStack() as stack:
        for p in paths.values():
            stack.enter_context(router(p))
        yield {
            "central": f"tls/localhost:{cport}",
            "site-a": f"tls/localhost:{aport}",
            "site-b": f"tls/localhost:{bport}",
        }


def test_approval_from_central_reaches_the_right_plant_only(
    two_sites: dict[str, str], certs: Path
) -> None:
    def cli(where: str, name: str) -> zenoh.Config:
        return client_config(two_sites[where], certs, name, user=name)

    at = {p: Inbox() for p in ("mill", "ball")}
    seen_central = Inbox()
    with sessions(
        cli("site-a", "controller.mill"),
        cli("site-a", "controller.ball"),
        cli("central", "viewer"),
        cli("central", "approver"),
        cli("site-b", "controller.rod"),
        cli("site-a", "monitor-1"),
        cli("site-b", "monitor-2"),
    ) as (mill, ball, viewer, approver, rod, mon_a, mon_b):
        mill.declare_subscriber("mpm/mill/model/approved", at["mill"])
        ball.declare_subscriber("mpm/ball/model/approved", at["ball"])
        viewer.declare_subscriber("mpm/**", seen_central)
        # plant data of both sites reaches the centre through the site routers
        wait_route(mill, seen_central, "mpm/mill/cv/PSE")
        wait_route(rod, seen_central, "mpm/rod/cv/PSE")
        # each site's monitor sees its plants, and its verdicts reach the centre
        at_a, at_b = Inbox(), Inbox()
        mon_a.declare_subscriber("mpm/mill/**", at_a)
        mon_b.declare_subscriber("mpm/rod/**", at_b)
        wait_route(mill, at_a, "mpm/mill/cv/LOAD")
        wait_route(rod, at_b, "mpm/rod/cv/LOAD")
        wait_route(mon_a, seen_central, "mpm/mill/monitor/verdict")
        wait_route(mon_b, seen_central, "mpm/rod/monitor/verdict")
        # a site-b controller cannot speak for a site-a plant, even through the centre
        assert (
            puts_then_fence(rod, seen_central, [("mpm/mill/cv/PSE", "x")], "mpm/rod/cv/PSE")
            == set()
        )
        # the central approver's approval of ball reaches ball, not mill
        wait_route(approver, at["ball"], "mpm/ball/model/approved")
        assert at["ball"].keys() and set(at["ball"].keys()) == {"mpm/ball/model/approved"}
        wait_route(approver, at["mill"], "mpm/mill/model/approved")
        assert set(at["mill"].keys()) == {"mpm/mill/model/approved"}
