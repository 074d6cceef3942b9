"""The bridge's site file (``site.toml``): the OPC UA server, the tag map, the model file.

::

    [plant]
    name = "mill"                       # the plant's Zenoh key chunk
    model = "mill-model.toml"           # model file, relative to this file
    clock_rate = 1.0                    # plant seconds per wall second (>1: replays only)
    clock_origin_s = 1.8e9              # replays: wall epoch s at which the run's clock is 0
    max_wait_s = 10.0                   # wait past a cut-off for a late server (default T)
    [opcua]
    endpoint = "opc.tcp://dcs.example:4840/"
    security = "Basic256Sha256,SignAndEncrypt"   # or "None" (the default)
    certificate = "pki/bridge-cert.der"          # with private_key, for a secure channel
    private_key = "pki/bridge-key.pem"
    [[tag]]
    node = "ns=2;s=mill.LOAD"           # OPC UA node id
    signal = "LOAD"                     # a CV or MV of the model, or <CV>_SP
    scale = 0.01                        # model value = scale * value + offset
    [zenoh]                             # as in mpm.toml

Every error names the file and the key (one line, exit 2).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from monitor.config import default_config_text
from monitor.errors import ConfigError
from monitor.tomlcheck import TableReader, read_toml
from monitor.wire.transport import ZenohSettings, parse_zenoh_table
from sim.model_file import ModelFile, read_model_file

__all__ = ["SECURITY_MODES", "OpcUaSettings", "Site", "Tag", "load_site"]

SECURITY_MODES = ("None", "Basic256Sha256,Sign", "Basic256Sha256,SignAndEncrypt")
SETPOINT_SUFFIX = "_SP"


@dataclass(frozen=True)
class Tag:
    """One OPC UA node feeding one signal: ``kind`` is ``cv``, ``mv`` or ``sp``."""

    node: str
    kind: str
    name: str
    scale: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class OpcUaSettings:
    """How the bridge connects and subscribes."""

    endpoint: str
    security: str = "None"
    certificate: str | None = None
    private_key: str | None = None
    server_certificate: str | None = None
    application_uri: str = "urn:mpm:bridge"
    user: str | None = None
    password: str | None = None
    publishing_interval_ms: float = 1000.0
    queue_size: int = 1
    timeout_s: float = 4.0


@dataclass(frozen=True)
class Site:
    """A parsed site file."""

    plant: str
    model: ModelFile
    opcua: OpcUaSettings
    tags: tuple[Tag, ...]
    zenoh: ZenohSettings
    max_hold_s: float
    source: str
    clock_rate: float = 1.0
    clock_origin_s: float | None = None
    max_wait_s: float = 0.0


def _path(base: Path, tab: TableReader, name: str) -> str | None:
    if not tab.has(name):
        return None
    value = tab.string(name)
    path = (base / value).resolve()
    if not path.is_file():
        raise tab.error(name, f"no such file {str(path)!r}")
    return str(path)


def _opcua(tab: TableReader, base: Path) -> OpcUaSettings:
    endpoint = tab.string("endpoint")
    if not endpoint.startswith("opc.tcp://"):
        raise tab.error("endpoint", f"expected opc.tcp://HOST:PORT/..., got {endpoint!r}")
    security = tab.string("security", "None", choices=SECURITY_MODES)
    cert, key = _path(base, tab, "certificate"), _path(base, tab, "private_key")
    if security != "None" and (cert is None or key is None):
        raise tab.error(
            "certificate" if cert is None else "private_key",
            "a secure channel needs certificate and private_key",
        )
    user = tab.string("user") if tab.has("user") else None
    password = None
    if tab.has("password_file"):
        pw_path = _path(base, tab, "password_file")
        assert pw_path is not None
        password = Path(pw_path).read_text().strip()
    if (user is None) != (password is None):
        raise tab.error(
            "user" if user is None else "password_file", "user and password_file go together"
        )
    settings = OpcUaSettings(
        endpoint=endpoint,
        security=security,
        certificate=cert,
        private_key=key,
        server_certificate=_path(base, tab, "server_certificate"),
        application_uri=tab.string("application_uri", "urn:mpm:bridge"),
        user=user,
        password=password,
        publishing_interval_ms=tab.number(
            "publishing_interval_ms", 1000.0, minimum=10.0, maximum=60_000.0
        ),
        queue_size=tab.integer("queue_size", 1, minimum=1, maximum=10_000),
        timeout_s=tab.number("timeout_s", 4.0, exclusive_minimum=0.0, maximum=120.0),
    )
    tab.done()
    return settings


def _tags(items: list[TableReader], model_file: ModelFile, source: str) -> tuple[Tag, ...]:
    m = model_file.model
    kinds = {c: "cv" for c in m.cv_names} | {v: "mv" for v in m.mv_names}
    kinds |= {c + SETPOINT_SUFFIX: "sp" for c in m.cv_names}
    tags, seen_nodes, seen_signals = [], set(), set()
    for tab in items:
        node, signal = tab.string("node"), tab.string("signal")
        if signal not in kinds:
            raise tab.error(
                "signal",
                f"{signal!r} is not a CV, MV or set-point of the model ({', '.join(kinds)})",
            )
        if node in seen_nodes or signal in seen_signals:
            raise tab.error("node" if node in seen_nodes else "signal", "mapped twice")
        seen_nodes.add(node)
        seen_signals.add(signal)
        name = signal.removesuffix(SETPOINT_SUFFIX) if kinds[signal] == "sp" else signal
        tags.append(
            Tag(node, kinds[signal], name, tab.number("scale", 1.0), tab.number("offset", 0.0))
        )
        tab.done()
    needed = (*m.cv_names, *m.mv_names, *(c + SETPOINT_SUFFIX for c in m.cv_names))
    missing = [s for s in needed if s not in seen_signals]
    if missing:
        raise ConfigError(
            f"{source}: tag: no node for {', '.join(missing)} "
            "(every CV, MV and CV set-point needs one: the monitor's rows hold all three)"
        )
    return tuple(tags)


def load_site(path: Path | str) -> Site:
    """Read and check a site file and the model file it names."""
    source = str(path)
    root = TableReader(read_toml(path), source)
    base = Path(path).resolve().parent
    plant_tab = root.table("plant")
    plant = plant_tab.string("name")
    model_path = _path(base, plant_tab, "model")
    if model_path is None:
        raise plant_tab.missing("model")
    model_file = read_model_file(model_path)
    if model_file.operating_point is None:
        raise plant_tab.error(
            "model", "a plain model JSON has no operating point; give a full model file"
        )
    sample_s = model_file.model.sample_time_h * 3600.0
    max_hold = plant_tab.number("max_hold_s", 3.0 * sample_s, exclusive_minimum=0.0)
    max_wait = plant_tab.number("max_wait_s", sample_s, minimum=0.0)
    clock_rate = plant_tab.number("clock_rate", 1.0, exclusive_minimum=0.0, maximum=1e4)
    origin = (
        plant_tab.number("clock_origin_s", -1.0, minimum=0.0)
        if "clock_origin_s" in plant_tab.data
        else None
    )
    plant_tab.done()
    opcua = _opcua(root.table("opcua"), base)
    tags = _tags(root.array_of_tables("tag"), model_file, source)
    zenoh_tab = root.table("zenoh")
    defaults = read_toml("<bundled>/mpm.toml", text=default_config_text())["zenoh"]
    zenoh_settings = parse_zenoh_table(TableReader({**defaults, **zenoh_tab.data}, source, "zenoh"))
    root.done()
    return Site(
        plant,
        model_file,
        opcua,
        tags,
        zenoh_settings,
        max_hold,
        source,
        clock_rate,
        origin,
        max_wait,
    )
