"""Zenoh router configurations of a deployment: development, site and central routers.

The shipped files in ``deploy/zenoh/`` are renderings of :func:`router_config`, and a
site makes its own the same way (``mpm router-config site --plant mill --plant ball``):
the plant-specific part of the access control (one controller identity per plant) is
generated, so nothing is edited by hand per plant.

Identities are certificate common names (mutual TLS) **and** user names (the router's
credentials dictionary); a subject matches only when both do. The conventions:

==================  =======================  =========================================
identity            name (CN = user name)    may
==================  =======================  =========================================
plant controller    ``controller.<plant>``   put ``mpm/<plant>/{mv,cv,sp}/**``,
                                             ``mpm/<plant>/model``, ``model/events``;
                                             answer ``model`` and ``history``; declare
                                             ``mpm/<plant>/alive/controller``; subscribe
                                             to its own ``model/approved``
monitor             ``monitor-<n>``          read ``mpm/**``; put and answer
                                             ``mpm/*/monitor/**``; declare
                                             ``mpm/*/alive/monitor`` and
                                             ``mpm/@monitors/**``
approver            e.g. ``approver``        read ``mpm/**``; put
                                             ``mpm/*/model/approved`` (only they may)
viewer              e.g. ``viewer``          read ``mpm/**``
site router         ``router.<site>``        bridge its own plants' keys to the central
central router      ``router.central``       bridge everything to the site
==================  =======================  =========================================

Everything else is denied (``default_permission: "deny"``): an identity in no subject
can connect but neither send nor receive anything under ``mpm``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any, Literal

__all__ = [
    "PLACEHOLDER_PASSWORD",
    "RouterKind",
    "acl_block",
    "render_json5",
    "router_config",
]

RouterKind = Literal["dev", "site", "central"]

#: The router's own password in shipped files; ``mpm router`` refuses to start with it.
PLACEHOLDER_PASSWORD = "CHANGE-ME"

_READ_IN = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
_ALL = [
    "put",
    "delete",
    "query",
    "reply",
    "declare_subscriber",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]


def _rule(
    rid: str, flows: Sequence[str], messages: Sequence[str], keys: Sequence[str]
) -> dict[str, Any]:
    return {
        "id": rid,
        "permission": "allow",
        "flows": list(flows),
        "messages": list(messages),
        "key_exprs": list(keys),
    }


def _subject(sid: str, name: str, user: bool = True) -> dict[str, Any]:
    subject: dict[str, Any] = {"id": sid, "cert_common_names": [name]}
    if user:
        subject["usernames"] = [name]
    return subject


def _check_name(kind: str, name: str) -> None:
    bad = not name or any(c in name for c in "/*$?#:@ \t\n\"'")
    if bad:
        raise ValueError(
            f"{kind} name {name!r}: must be non-empty, no '/', '*', ':', '@' or spaces"
        )


def acl_block(
    prefix: str = "mpm",
    plants: Sequence[str] = (),
    monitors: Sequence[str] = (),
    approvers: Sequence[str] = (),
    viewers: Sequence[str] = (),
    bridges: Mapping[str, Sequence[str] | None] | None = None,
) -> dict[str, Any]:
    """The ``access_control`` table for the given identities (default deny).

    Parameters
    ----------
    prefix
        Key prefix of the deployment (``mpm``).
    plants
        Plant ids whose controllers connect to this router (one subject each).
    monitors, approvers, viewers
        Names (certificate CN = user name) of each role.
    bridges
        Router identities linked to this one, mapped to the plants whose keys they may
        send in (``None``: all of ``prefix/**``). A central router lists each site's
        plants; a site router lists the central router with ``None``.
    """
    for kind, names in (
        ("plant", plants),
        ("monitor", monitors),
        ("approver", approvers),
        ("viewer", viewers),
        ("router", list(bridges or {})),
    ):
        for name in names:
            _check_name(kind, name)
    everything = [f"{prefix}/**", f"{prefix}/@monitors/**"]
    rules = [
        # What the router may send out to an identity it knows; what reaches each one is
        # bounded by what the others may send in.
        _rule("deliver", ["egress"], _ALL, everything),
        _rule("read", ["ingress"], _READ_IN, everything),
        _rule(
            "monitor-write",
            ["ingress"],
            ["put", "declare_queryable", "reply"],
            [f"{prefix}/*/monitor/**"],
        ),
        _rule(
            "monitor-alive",
            ["ingress"],
            ["liveliness_token"],
            [f"{prefix}/*/alive/monitor", f"{prefix}/@monitors/**"],
        ),
        _rule("approve", ["ingress"], ["put"], [f"{prefix}/*/model/approved"]),
    ]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for plant in plants:
        base = f"{prefix}/{plant}"
        rid = f"controller-{plant}"
        rules += [
            _rule(
                f"{rid}-publish",
                ["ingress"],
                ["put"],
                [
                    f"{base}/mv/**",
                    f"{base}/cv/**",
                    f"{base}/sp/**",
                    f"{base}/model",
                    f"{base}/model/events",
                ],
            ),
            _rule(
                f"{rid}-answer",
                ["ingress"],
                ["declare_queryable", "reply"],
                [f"{base}/model", f"{base}/history"],
            ),
            _rule(f"{rid}-alive", ["ingress"], ["liveliness_token"], [f"{base}/alive/controller"]),
            _rule(f"{rid}-listen", ["ingress"], ["declare_subscriber"], [f"{base}/model/approved"]),
        ]
        subjects.append(_subject(rid, f"controller.{plant}"))
        policies.append(
            {
                "id": rid,
                "rules": [
                    "deliver",
                    f"{rid}-publish",
                    f"{rid}-answer",
                    f"{rid}-alive",
                    f"{rid}-listen",
                ],
                "subjects": [rid],
            }
        )
    for role, names, extra in (
        ("monitor", monitors, ["monitor-write", "monitor-alive"]),
        ("approver", approvers, ["approve"]),
        ("viewer", viewers, []),
    ):
        if not names:
            continue
        ids = [f"{role}-{name}" if not name.startswith(role) else name for name in names]
        subjects += [_subject(sid, name) for sid, name in zip(ids, names, strict=True)]
        policies.append({"id": f"{role}s", "rules": ["deliver", "read", *extra], "subjects": ids})
    for router, bridged in (bridges or {}).items():
        rid = f"bridge-{router}"
        keys = everything if bridged is None else [f"{prefix}/{p}/**" for p in bridged]
        if bridged is not None:
            keys.append(f"{prefix}/@monitors/**")
        rules.append(_rule(rid, ["ingress"], _ALL, keys))
        # User/password authenticates the side that connects only, so a router link is
        # matched on the peer router's certificate (mutual TLS authenticates both sides).
        subjects.append(_subject(rid, router, user=False))
        policies.append({"id": rid, "rules": ["deliver", rid], "subjects": [rid]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(
    kind: RouterKind,
    *,
    prefix: str = "mpm",
    site: str = "site-a",
    plants: Sequence[str] = ("mill",),
    monitors: Sequence[str] = ("monitor-1", "monitor-2"),
    approvers: Sequence[str] = ("approver",),
    viewers: Sequence[str] = ("viewer",),
    sites: Mapping[str, Sequence[str]] | None = None,
    listen: Sequence[str] | None = None,
    central: Sequence[str] = ("tls/central.example.org:7447",),
    certs_dir: str = "/etc/mpm/certs",
    credentials: str = "/etc/mpm/zenoh/credentials.txt",
    password: str = PLACEHOLDER_PASSWORD,
) -> dict[str, Any]:
    """A router configuration as a dict (what :func:`render_json5` writes).

    ``dev``: loopback TCP, no authentication, no access control, for one machine.
    ``site``: mutual TLS on ``listen``, user/password, default-deny ACL for the site's
    ``plants``, ``monitors``, ``approvers`` and ``viewers``, and a link to the central
    router(s) at ``central`` (empty: a stand-alone site). ``central``: the same
    security, for ``approvers`` and ``viewers`` at the centre and one bridge per entry
    of ``sites`` (site name -> its plants).
    """
    base: dict[str, Any] = {
        "mode": "router",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "timestamping": {"enabled": {"router": True, "peer": False, "client": False}},
        # The admin space is readable by nobody once the ACL is on (default deny).
        "adminspace": {"enabled": True, "permissions": {"read": True, "write": False}},
    }
    if kind == "dev":
        base["listen"] = {"endpoints": list(listen or ["tcp/127.0.0.1:7447"])}
        return base
    if kind not in ("site", "central"):
        raise ValueError(f"unknown router kind {kind!r} (dev, site or central)")
    name = f"router.{site}" if kind == "site" else "router.central"
    _check_name("site", site)
    base["listen"] = {"endpoints": list(listen or ["tls/0.0.0.0:7447"])}
    base["transport"] = {
        "link": {
            "tls": {
                "root_ca_certificate": f"{certs_dir}/ca.pem",
                "listen_certificate": f"{certs_dir}/{name}.pem",
                "listen_private_key": f"{certs_dir}/{name}.key",
                "connect_certificate": f"{certs_dir}/{name}.pem",
                "connect_private_key": f"{certs_dir}/{name}.key",
                "enable_mtls": True,
                "verify_name_on_connect": True,
            }
        },
        "auth": {"usrpwd": {"user": name, "password": password, "dictionary_file": credentials}},
    }
    if kind == "site":
        if central:
            base["connect"] = {
                "endpoints": list(central),
                "exit_on_failure": False,
                "timeout_ms": -1,
            }
        base["access_control"] = acl_block(
            prefix,
            plants=plants,
            monitors=monitors,
            approvers=approvers,
            viewers=viewers,
            bridges={"router.central": None} if central else None,
        )
    else:
        site_plants = dict(sites if sites is not None else {site: list(plants)})
        base["access_control"] = acl_block(
            prefix,
            approvers=approvers,
            viewers=viewers,
            bridges={f"router.{s}": list(p) for s, p in site_plants.items()},
        )
    return base


def render_json5(config: Mapping[str, Any], header: str) -> str:
    """``config`` as JSON5 text (plain JSON with a ``//`` comment header)."""
    lines = [f"// {line}".rstrip() for line in header.strip().splitlines()]
    return "\n".join(lines) + "\n" + json.dumps(config, indent=2) + "\n"
