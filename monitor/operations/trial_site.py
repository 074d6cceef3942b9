"""A throw-away secured site on this machine: test certificates, credentials, configurations.

:func:`make_trial_site` writes, under one directory, a TEST CA and a certificate per
identity, random passwords in a credentials file, the site router's configuration
(mutual TLS, user/password, default-deny access control for one plant, as
``mpm router-config site`` makes it) listening on 127.0.0.1, a signing key per identity
that signs (the controller's, each monitor's, the approver's; private files 0600), and
one ``mpm.toml`` per identity with its ``[zenoh]`` client table, its key directory and
the site's trust list (every signing key, each for its role). ``mpm demo --secure`` and
the tests run the stack through it; nothing else uses it, and a real site uses its own
PKI and keys.
"""

from __future__ import annotations

import secrets
from dataclasses import dataclass, field
from pathlib import Path

from monitor.operations.certs import make_test_certs
from monitor.operations.keys import load_signer, make_key
from monitor.operations.router_config import render_json5, router_config
from monitor.wire.signing import TrustedKey, public_key_text
from monitor.wire.transport import ZenohSettings

__all__ = ["TrialSite", "make_trial_site"]

ROUTER = "router.trial"


@dataclass(frozen=True)
class TrialSite:
    """Paths and settings of a trial site (see :func:`make_trial_site`)."""

    directory: Path
    router_config: Path
    listen: str
    connect: str
    configs: dict[str, Path] = field(default_factory=dict)
    settings: dict[str, ZenohSettings] = field(default_factory=dict)


def make_trial_site(
    directory: str | Path,
    port: int,
    plant: str = "mill",
    monitors: tuple[str, ...] = ("monitor-1",),
) -> TrialSite:
    """Write a trial site for ``plant`` whose router listens on ``tls/127.0.0.1:port``.

    Identities: ``controller.<plant>``, each of ``monitors``, ``approver`` and ``viewer``;
    ``configs[name]`` is that identity's ``mpm.toml`` and ``settings[name]`` the same as a
    :class:`ZenohSettings`.
    """
    d = Path(directory)
    certs = d / "certs"
    names = [f"controller.{plant}", *monitors, "approver", "viewer"]
    make_test_certs(certs, names=[ROUTER, *names], hosts=("localhost", "127.0.0.1"))
    passwords = {n: secrets.token_urlsafe(18) for n in [ROUTER, *names]}
    credentials = d / "credentials.txt"
    credentials.write_text("".join(f"{n}:{p}\n" for n, p in passwords.items()))
    credentials.chmod(0o600)
    cfg = router_config(
        "site",
        site="trial",
        plants=[plant],
        monitors=list(monitors),
        approvers=["approver"],
        viewers=["viewer"],
        listen=[f"tls/127.0.0.1:{port}"],
        central=(),
        certs_dir=str(certs),
        credentials=str(credentials),
        password=passwords[ROUTER],
    )
    router_file = d / "router.json5"
    router_file.write_text(render_json5(cfg, "trial site router (TEST certificates)"))
    router_file.chmod(0o600)
    connect = f"tls/localhost:{port}"
    site = TrialSite(d, router_file, f"tls/127.0.0.1:{port}", connect)
    roles = {f"controller.{plant}": "controller", "approver": "approval"}
    roles.update({m: "monitor" for m in monitors})
    trust: list[TrustedKey] = []
    for name, role in roles.items():
        make_key(d / "keys" / name, role)
        signer = load_signer(d / "keys" / name, role, name)
        trust.append(TrustedKey(signer.key.public_key(), role, name))
    trust_toml = "".join(
        f'\n[[zenoh.trust]]\nname = "{t.name}"\nrole = "{t.role}"\n'
        f'public_key = "{public_key_text(t.public)}"\n'
        for t in trust
    )
    for name in names:
        settings = ZenohSettings(
            mode="client",
            connect=(connect,),
            root_ca=str(certs / "ca.pem"),
            cert=str(certs / f"{name}.pem"),
            key=str(certs / f"{name}.key"),
            mtls=True,
            user=name,
            password=passwords[name],
            key_dir=str(d / "keys" / name),
            trust=tuple(trust),
        )
        text = (
            f"# trial site identity {name} (TEST certificate)\n[zenoh]\n"
            f'mode = "client"\nconnect = ["{connect}"]\n'
            f'root_ca = "{settings.root_ca}"\ncert = "{settings.cert}"\n'
            f'key = "{settings.key}"\nmtls = true\nuser = "{name}"\n'
            f'password = "{settings.password}"\nkey_dir = "{settings.key_dir}"\n' + trust_toml
        )
        path = d / f"{name}.toml"
        path.write_text(text)
        path.chmod(0o600)
        site.configs[name] = path
        site.settings[name] = settings
    return site
