"""A Zenoh router in a Python process: ``mpm router --config FILE``.

The same JSON5 files that ``zenohd -c FILE`` reads open a router-mode session here, so
a machine without ``zenohd`` (this project's tests, a laptop) runs the secured stack.
Routing, TLS and mutual TLS, user/password authentication, access control and the admin
space all work in a router-mode session; zenohd's plugins (REST, storage manager) do not
load in it.

:func:`load_router_config` checks the file before anything opens: it must parse, be in
router mode, not carry the placeholder password of the shipped templates, and every
certificate, key and credentials file it names must exist. Errors name the file and
the key (:class:`~monitor.errors.ConfigError`).
"""

from __future__ import annotations

import json
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import zenoh

from monitor.errors import ConfigError
from monitor.operations.router_config import PLACEHOLDER_PASSWORD

__all__ = ["load_router_config", "run_router"]

_FILE_KEYS = (
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/connect_certificate",
    "transport/link/tls/connect_private_key",
    "transport/auth/usrpwd/dictionary_file",
)


def _get(config: zenoh.Config, key: str) -> Any:
    try:
        return json.loads(config.get_json(key))
    except Exception:  # a key absent from this zenoh version's schema
        return None


def load_router_config(
    path: str | Path,
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    overrides: Sequence[str] = (),
) -> zenoh.Config:
    """Read and check a router configuration, applying command-line overrides.

    Parameters
    ----------
    path
        JSON5 file in zenohd's format.
    listen, connect
        If given, replace ``listen/endpoints`` / ``connect/endpoints``.
    overrides
        ``KEY:VALUE`` strings as zenohd's ``--cfg`` takes them (``KEY`` a ``/``-path,
        ``VALUE`` JSON5), applied in order.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    try:
        config = zenoh.Config.from_json5(text)
    except Exception as exc:  # zenoh raises ZError with the parser's message
        raise ConfigError(f"{p}: not a valid zenoh configuration: {exc}") from exc
    edits = [f"listen/endpoints:{json.dumps(list(listen))}"] if listen else []
    if connect:
        edits.append(f"connect/endpoints:{json.dumps(list(connect))}")
    for item in [*edits, *overrides]:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ConfigError(f"{p}: override {item!r}: expected KEY:VALUE")
        try:
            config.insert_json5(key, value)
        except Exception as exc:
            raise ConfigError(f"{p}: {key}: cannot set {value!r}: {exc}") from exc
    mode = _get(config, "mode")
    if mode != "router":
        raise ConfigError(f'{p}: mode: must be "router", got {mode!r}')
    if _get(config, "transport/auth/usrpwd/password") == PLACEHOLDER_PASSWORD:
        raise ConfigError(
            f"{p}: transport/auth/usrpwd/password: still the placeholder "
            f"{PLACEHOLDER_PASSWORD!r}; set this router's password"
        )
    for key in _FILE_KEYS:
        value = _get(config, key)
        if value and not Path(value).is_file():
            raise ConfigError(f"{p}: {key}: no such file {value}")
    return config


def run_router(config: zenoh.Config, stop: threading.Event, out: IO[str], label: str = "") -> None:
    """Open the router, print one ``ready`` JSON line on ``out``, serve until ``stop``."""
    session = zenoh.open(config)
    try:
        ready = {
            "event": "ready",
            "mode": "router",
            "zid": str(session.info.zid()),
            "listen": _get(config, "listen/endpoints") or [],
            "connect": _get(config, "connect/endpoints") or [],
            "access_control": bool(_get(config, "access_control/enabled")),
            "config": label,
        }
        out.write(json.dumps(ready) + "\n")
        out.flush()
        stop.wait()
    finally:
        session.close()
