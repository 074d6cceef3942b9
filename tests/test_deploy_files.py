"""The service units, the container recipe and the compose site are consistent and lint clean.

No container engine or systemd runs here: the units go through ``systemd-analyze
verify``; the Containerfile and compose file are checked for structure, and every
``mpm`` command line in them is parsed by the real ``mpm`` parser, every file they name
exists, and the compose site's credentials, certificates and router configuration agree.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from monitor.cli.main import build_parser
from monitor.config import load_config
from monitor.operations.router_config import render_json5, router_config
from tests.yaml_subset import load as load_yaml

ROOT = Path(__file__).resolve().parent.parent
DEPLOY = ROOT / "deploy"
COMPOSE = DEPLOY / "compose"
UNITS = ("mpm-router.service", "mpm-monitor@.service", "mpm-sim@.service")


def _parses(argv: list[str]) -> None:
    """``argv`` is a valid ``mpm`` command line (argparse exits 2 otherwise)."""
    args = build_parser().parse_args(argv)
    assert callable(args.func)


def _unit(path: Path) -> dict[str, list[str]]:
    keys: dict[str, list[str]] = {}
    for line in path.read_text().splitlines():
        if "=" in line and not line.startswith(("#", "[")):
            k, _, v = line.partition("=")
            keys.setdefault(k, []).append(v)
    return keys


def test_systemd_units_verify(tmp_path: Path) -> None:
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is not installed")
    mpm = Path(sys.executable).parent / "mpm"
    assert mpm.exists()
    names = []
    for unit in UNITS:
        text = (DEPLOY / "systemd" / unit).read_text().replace("/opt/mpm/venv/bin/mpm", str(mpm))
        name = unit.replace("@.", "@x1.")
        (tmp_path / name).write_text(text)
        names.append(name)
    run = subprocess.run(
        [analyze, "verify", *names], cwd=tmp_path, capture_output=True, text=True, timeout=60
    )
    ours = [line for line in run.stderr.splitlines() if any(n in line for n in names)]
    assert run.returncode == 0 and not ours, run.stderr


@pytest.mark.parametrize("unit", UNITS)
def test_systemd_unit_policy(unit: str) -> None:
    keys = _unit(DEPLOY / "systemd" / unit)
    assert keys["User"] == ["mpm"] and keys["Group"] == ["mpm"]
    assert keys["Restart"] == ["on-failure"]
    assert keys["StateDirectory"][0].startswith("mpm/")
    for hardening in ("NoNewPrivileges", "ProtectHome", "PrivateTmp", "PrivateDevices"):
        assert keys[hardening] == ["yes"], hardening
    assert keys["ProtectSystem"] == ["strict"]
    assert keys["CapabilityBoundingSet"] == [""]
    (exec_start,) = keys["ExecStart"]
    argv = exec_start.split()
    assert argv[0] == "/opt/mpm/venv/bin/mpm"
    subst = {"%i": "mill", "${STATE_DIRECTORY}": "/var/lib/mpm/x", "$MPM_SIM_ARGS": "--speed=1"}
    subst["${MPM_SCENARIO}"] = "nominal"
    _parses([subst.get(a, a.replace("%i", "mill")) for a in argv[1:]])
    sysusers = (DEPLOY / "systemd" / "mpm.sysusers.conf").read_text()
    assert re.search(r"^u mpm ", sysusers, re.M)


def test_containerfile_lint() -> None:
    lines = [
        line.strip()
        for line in (DEPLOY / "container" / "Containerfile").read_text().splitlines()
        if line.strip() and not line.lstrip().startswith("#")
    ]
    instructions = [line.split()[0] for line in lines if re.match(r"[A-Z]+\s", line)]
    assert instructions[0] == "FROM"
    base = lines[0].split()[1]
    assert ":" in base and not base.endswith(":latest"), "pin the base image's tag"
    assert "ADD" not in instructions, "COPY, not ADD"
    for line in lines:
        if line.startswith("COPY "):
            for src in line.split()[1:-1]:
                assert (ROOT / src).exists(), f"COPY source {src} missing"
    user_at = instructions.index("USER")
    assert user_at < instructions.index("ENTRYPOINT")
    user = next(line for line in lines if line.startswith("USER ")).split()[1]
    assert user.split(":")[0] not in ("0", "root")
    entry = json.loads(next(line for line in lines if line.startswith("ENTRYPOINT "))[11:])
    cmd = json.loads(next(line for line in lines if line.startswith("CMD "))[4:])
    assert entry == ["mpm"]
    _parses(cmd)
    text = "\n".join(lines)
    assert "PIP_NO_CACHE_DIR=1" in text and "sudo" not in text


def test_compose_site() -> None:
    doc = load_yaml((COMPOSE / "compose.yaml").read_text())
    services = doc["services"]
    assert set(services) == {"certs", "router", "sim", "monitor"}
    assert set(doc["volumes"]) == {"certs", "monitor-state", "keys"}
    build = services["certs"]["build"]
    assert (COMPOSE / build["context"] / build["dockerfile"]).resolve().is_file()
    site_files: dict[str, Path] = {}
    for name, svc in services.items():
        assert svc["image"] == "mpm-monitor:latest", name
        if name in ("sim", "monitor"):  # signing keys in the shared, writable volume
            key_dir = svc["environment"]["MPM_KEY_DIR"]
            assert f"keys:{key_dir}" in svc["volumes"], name
        _parses(svc["command"])
        for vol in svc["volumes"]:
            src, dst = vol.split(":")[:2]
            if src.startswith("."):
                assert (COMPOSE / src).is_dir()
                site_files[dst] = COMPOSE
            else:
                assert src in doc["volumes"], f"{name}: volume {src} not declared"
        if name != "certs":
            assert svc["read_only"] is True and svc["cap_drop"] == ["ALL"], name
            assert svc["security_opt"] == ["no-new-privileges:true"], name
    creds = dict(
        line.split(":", 1) for line in (COMPOSE / "credentials.txt").read_text().splitlines()
    )

    def site_path(container_path: str) -> Path:
        assert container_path.startswith("/etc/mpm/site/")
        return COMPOSE / container_path.removeprefix("/etc/mpm/site/")

    # each service's [zenoh] identity: certificate CN = user, password in the router's file
    for name, cn in (("sim", "controller.mill"), ("monitor", "monitor-1")):
        cmd = services[name]["command"]
        settings = load_config(site_path(cmd[cmd.index("--config") + 1])).zenoh
        assert settings.user == cn and settings.cert == f"/etc/mpm/certs/{cn}.pem"
        assert settings.password == creds[cn]
        assert settings.mtls and settings.connect == ("tls/router:7447",)
    approver = load_config(COMPOSE / "approver.toml")
    assert approver.zenoh.password == creds[approver.zenoh.user]
    # the router's file is the generator's output for this site, its password in --cfg
    cmd = services["router"]["command"]
    router_file = site_path(cmd[cmd.index("--config") + 1])
    shipped = zenoh.Config.from_file(str(router_file))
    fresh = zenoh.Config.from_json5(
        render_json5(
            router_config(
                "site",
                central=(),
                certs_dir="/etc/mpm/certs",
                credentials="/etc/mpm/site/credentials.txt",
            ),
            "",
        )
    )
    for key in ("listen", "connect", "transport", "access_control"):
        assert json.loads(shipped.get_json(key)) == json.loads(fresh.get_json(key)), key
    cfg = cmd[cmd.index("--cfg") + 1]
    assert cfg == f'transport/auth/usrpwd/password:"{creds["router.site-a"]}"'
    assert "router" in services["certs"]["command"]  # the name the clients dial is in the SAN
