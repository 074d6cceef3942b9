"""Zenoh configuration, sessions and the key expressions of the live service.

The ``[zenoh]`` table of ``mpm.toml`` becomes a :class:`ZenohSettings` (the command
line's ``--connect`` / ``--listen`` are :mod:`monitor.cli.zenoh_options`).
The default is loopback only: peer mode, no multicast scouting, no credentials, and
with no endpoint given the machine's local bus (:mod:`monitor.wire.local_bus`), so
processes on one machine find each other with no flag. TLS and user/password fields
are passed through to Zenoh when set.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import zenoh

from monitor.errors import ConfigError
from monitor.tomlcheck import TableReader
from monitor.wire.local_bus import default_local_port, local_bus_sections
from monitor.wire.signing import TrustedKey, parse_trust_entries

__all__ = [
    "DEFAULT_PLANT",
    "DEFAULT_PREFIX",
    "Keys",
    "ZenohSettings",
    "check_endpoint",
    "history_range",
    "keys",
    "open_session",
    "parse_signal_key",
    "parse_zenoh_table",
    "stream_publisher",
    "zenoh_config",
]

DEFAULT_PREFIX = "mpm"
DEFAULT_PLANT = "mill"
MODES = ("peer", "client", "router")


@dataclass(frozen=True)
class ZenohSettings:
    """How a process joins the bus (the ``[zenoh]`` table).

    Attributes
    ----------
    mode : ``"peer"`` (default), ``"client"`` or ``"router"`` (a router-mode session
        stands in for zenohd in tests and small deployments).
    connect, listen : endpoints such as ``"tcp/127.0.0.1:7447"``.
    multicast_scouting : UDP multicast discovery; off by default (loopback only).
    prefix : first chunk of every key (``mpm``).
    root_ca, cert, key, mtls : TLS files (PEM) and mutual TLS; passed to Zenoh when set.
    user, password, credentials_file : Zenoh user/password authentication.
    local_port : the machine's local bus port (0: none), used when no endpoint is given.
    key_dir : where this process's signing keys live (:mod:`monitor.operations.keys`).
    trust : the public keys it trusts (``[[zenoh.trust]]``); empty: its key directory's.
    """

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = False
    prefix: str = DEFAULT_PREFIX
    root_ca: str | None = None
    cert: str | None = None
    key: str | None = None
    mtls: bool = False
    user: str | None = None
    password: str | None = None
    credentials_file: str | None = None
    local_port: int = field(default_factory=default_local_port)

    @property
    def on_local_bus(self) -> bool:
        """A peer given no endpoint and no scouting joins the machine's local bus."""
        return (
            self.mode == "peer"
            and not self.connect
            and not self.listen
            and not self.multicast_scouting
            and self.local_port != 0
        )

    key_dir: str | None = None
    trust: tuple[TrustedKey, ...] = ()


def _endpoints(tab: TableReader, name: str) -> tuple[str, ...]:
    value = tab.raw(name, [])
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise tab.error(name, "expected a list of endpoint strings such as 'tcp/127.0.0.1:7447'")
    for v in value:
        check_endpoint(v, lambda problem, n=name: tab.error(n, problem))
    return tuple(value)


def check_endpoint(endpoint: str, error: Any) -> None:
    """Raise ``error(problem)`` unless ``endpoint`` reads ``PROTOCOL/ADDRESS``."""
    proto, sep, rest = endpoint.partition("/")
    if not sep or not proto or not rest:
        raise error(f"endpoint {endpoint!r} is not PROTOCOL/ADDRESS (e.g. tcp/127.0.0.1:7447)")


def _optional_string(tab: TableReader, name: str) -> str | None:
    value = tab.raw(name)
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise tab.error(name, f"expected a non-empty string, got {value!r}")
    return value


def parse_zenoh_table(tab: TableReader) -> ZenohSettings:
    """Read the ``[zenoh]`` table strictly (errors name the file and the key)."""
    mode = tab.string("mode", choices=MODES)
    connect = _endpoints(tab, "connect")
    listen = _endpoints(tab, "listen")
    scouting = tab.raw("multicast_scouting", False)
    if not isinstance(scouting, bool):
        raise tab.error("multicast_scouting", f"expected true or false, got {scouting!r}")
    mtls = tab.raw("mtls", False)
    if not isinstance(mtls, bool):
        raise tab.error("mtls", f"expected true or false, got {mtls!r}")
    local_port = tab.raw("local_port")
    if local_port is None:
        local_port = default_local_port()
    elif not isinstance(local_port, int) or isinstance(local_port, bool):
        raise tab.error("local_port", f"expected a port 1-65535 or 0, got {local_port!r}")
    elif not 0 <= local_port <= 65535:
        raise tab.error("local_port", f"expected a port 1-65535 or 0, got {local_port}")
    prefix = tab.string("prefix")
    if not prefix or any(c in prefix for c in "*?#$ ") or prefix.startswith("/"):
        raise tab.error("prefix", f"{prefix!r} is not a plain key chunk (no wildcards)")
    settings = ZenohSettings(
        mode=mode,
        connect=connect,
        listen=listen,
        multicast_scouting=scouting,
        prefix=prefix.rstrip("/"),
        root_ca=_optional_string(tab, "root_ca"),
        cert=_optional_string(tab, "cert"),
        key=_optional_string(tab, "key"),
        mtls=mtls,
        user=_optional_string(tab, "user"),
        password=_optional_string(tab, "password"),
        credentials_file=_optional_string(tab, "credentials_file"),
        local_port=local_port,
        key_dir=_optional_string(tab, "key_dir"),
        trust=parse_trust_entries(
            tab.raw("trust", []), lambda problem: tab.error("trust", problem)
        ),
    )
    if (settings.cert is None) != (settings.key is None):
        raise tab.error("cert" if settings.cert is None else "key", "cert and key go together")
    if (settings.user is None) != (settings.password is None):
        raise tab.error(
            "user" if settings.user is None else "password", "user and password go together"
        )
    tab.done()
    return settings


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """The :class:`zenoh.Config` for ``settings`` (one JSON5 document)."""
    doc: dict[str, Any] = {
        "mode": settings.mode,
        "connect": {"endpoints": list(settings.connect)},
        "listen": {"endpoints": list(settings.listen)},
        "scouting": {"multicast": {"enabled": settings.multicast_scouting}},
    }
    if settings.on_local_bus:
        doc.update(local_bus_sections(settings.local_port))
    transport: dict[str, Any] = {}
    tls: dict[str, Any] = {}
    if settings.root_ca:
        tls["root_ca_certificate"] = settings.root_ca
    if settings.cert and settings.key:
        tls.update(
            listen_certificate=settings.cert,
            listen_private_key=settings.key,
            connect_certificate=settings.cert,
            connect_private_key=settings.key,
        )
    if settings.mtls:
        tls["enable_mtls"] = True
    if tls:
        transport["link"] = {"tls": tls}
    if settings.user and settings.password:
        usrpwd: dict[str, Any] = {"user": settings.user, "password": settings.password}
        if settings.credentials_file:
            usrpwd["dictionary_file"] = settings.credentials_file
        transport["auth"] = {"usrpwd": usrpwd}
    if transport:
        doc["transport"] = transport
    return zenoh.Config.from_json5(json.dumps(doc))


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a Zenoh session; use it as a context manager (an unclosed session hangs exit).

    Raises
    ------
    ConfigError
        If Zenoh refuses the configuration or cannot open (e.g. an endpoint in use).
    """
    try:
        return zenoh.open(zenoh_config(settings))
    except zenoh.ZError as err:
        raise ConfigError(f"zenoh: cannot open a session: {err}") from err


@dataclass(frozen=True)
class Keys:
    """The key expressions of one plant under ``prefix`` (see the README's key table)."""

    prefix: str
    plant: str

    @property
    def root(self) -> str:
        return f"{self.prefix}/{self.plant}"

    def mv(self, name: str) -> str:
        return f"{self.root}/mv/{name}"

    def cv(self, name: str) -> str:
        return f"{self.root}/cv/{name}"

    def sp(self, name: str) -> str:
        return f"{self.root}/sp/{name}"

    def signal(self, kind: str, name: str) -> str:
        """``kind`` is ``"mv"``, ``"cv"`` or ``"sp"``."""
        if kind not in ("mv", "cv", "sp"):
            raise ValueError(f"unknown signal kind {kind!r}")
        return f"{self.root}/{kind}/{name}"

    def signal_pattern(self, kind: str) -> str:
        """Every signal of one kind: ``<root>/<kind>/*``."""
        return self.signal(kind, "*")

    @property
    def model(self) -> str:
        return f"{self.root}/model"

    @property
    def approved(self) -> str:
        return f"{self.root}/model/approved"

    @property
    def events(self) -> str:
        return f"{self.root}/model/events"

    @property
    def history(self) -> str:
        return f"{self.root}/history"

    @property
    def alive_controller(self) -> str:
        return f"{self.root}/alive/controller"

    @property
    def alive_monitor(self) -> str:
        return f"{self.root}/alive/monitor"

    @property
    def verdict(self) -> str:
        return f"{self.root}/monitor/verdict"

    @property
    def proposal(self) -> str:
        return f"{self.root}/monitor/proposal"

    @property
    def monitor_event(self) -> str:
        return f"{self.root}/monitor/event"

    @property
    def health(self) -> str:
        return f"{self.root}/monitor/health"


def keys(prefix: str = DEFAULT_PREFIX, plant: str = DEFAULT_PLANT) -> Keys:
    """The key expressions of ``plant`` under ``prefix``; refuses wildcards in either."""
    for what, value in (("prefix", prefix), ("plant", plant)):
        if not value or any(c in value for c in "*?#$/ "):
            raise ConfigError(f"{what} {value!r} must be one plain key chunk (no '/', no '*')")
    return Keys(prefix, plant)


def parse_signal_key(key: str, prefix: str = DEFAULT_PREFIX) -> tuple[str, str, str] | None:
    """``(plant, kind, name)`` of a signal key such as ``mpm/mill/cv/LOAD``, else ``None``."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != prefix or parts[2] not in ("mv", "cv", "sp"):
        return None
    return parts[1], parts[2], parts[3]


def history_range(parameters: zenoh.Parameters) -> tuple[int, int]:
    """The seqs a history query asks for: its ``from_seq`` and ``to_seq`` parameters
    (the whole history without them); :class:`ValueError` names a bad one."""

    def get(name: str, default: int) -> int:
        value = parameters.get(name)
        if value is None or value == "":
            return default
        try:
            return int(value)
        except ValueError:
            raise ValueError(f"{name}={value!r} is not an integer") from None

    return get("from_seq", 0), get("to_seq", 2**62)


def stream_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher as the contract wants every plant stream and model key: JSON, reliable,
    blocking congestion control (a slow subscriber slows the publisher, never loses a put)."""
    return session.declare_publisher(
        key,
        encoding=zenoh.Encoding.APPLICATION_JSON,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )
