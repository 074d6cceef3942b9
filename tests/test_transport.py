"""The [zenoh] table, session options and key expressions, with real loopback sessions."""

from __future__ import annotations

import argparse
import queue
from pathlib import Path

import pytest
import zenoh

from monitor.cli.zenoh_options import add_zenoh_arguments, settings_from_args
from monitor.config import load_config
from monitor.errors import ConfigError
from monitor.wire import payload as pl
from monitor.wire.transport import (
    ZenohSettings,
    keys,
    open_session,
    parse_signal_key,
    zenoh_config,
)
from tests.zenoh_helpers import free_endpoint, peer, wait_for


def test_default_is_loopback_peer_without_multicast() -> None:
    settings = load_config().zenoh
    assert settings == ZenohSettings()
    assert (settings.mode, settings.connect, settings.listen) == ("peer", (), ())
    cfg = zenoh_config(settings)
    assert cfg.get_json("scouting/multicast/enabled") == "false"
    assert cfg.get_json("transport/auth/usrpwd/user") == "null"


def test_user_file_overrides_zenoh(tmp_path: Path) -> None:
    path = tmp_path / "mpm.toml"
    path.write_text(
        '[zenoh]\nmode = "client"\nconnect = ["tcp/127.0.0.1:7447"]\nprefix = "site"\n'
        'root_ca = "ca.pem"\ncert = "c.pem"\nkey = "c.key"\nmtls = true\n'
        'user = "mon"\npassword = "pw"\n'
    )
    settings = load_config(path).zenoh
    assert settings.mode == "client" and settings.connect == ("tcp/127.0.0.1:7447",)
    assert settings.prefix == "site"
    cfg = zenoh_config(settings)
    assert cfg.get_json("transport/link/tls/root_ca_certificate") == '"ca.pem"'
    assert cfg.get_json("transport/link/tls/connect_private_key") == '"c.key"'
    assert cfg.get_json("transport/link/tls/enable_mtls") == "true"
    assert cfg.get_json("transport/auth/usrpwd/password") == '"pw"'


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ('mode = "mesh"', "zenoh.mode"),
        ('connect = "tcp/127.0.0.1:1"', "zenoh.connect"),
        ('listen = ["127.0.0.1:7447"]', "zenoh.listen"),
        ('multicast_scouting = "no"', "zenoh.multicast_scouting"),
        ('prefix = "a/*"', "zenoh.prefix"),
        ('cert = "c.pem"', "zenoh.key"),
        ('user = "u"', "zenoh.password"),
        ("password = 3", "zenoh.password"),
        ("colour = 1", "colour"),
    ],
)
def test_bad_zenoh_table_names_file_and_key(tmp_path: Path, text: str, key: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(f"[zenoh]\n{text}\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value).startswith(f"{path}: ")
    assert key in str(info.value)


def test_command_line_endpoints_replace_the_file() -> None:
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    base = ZenohSettings(connect=("tcp/127.0.0.1:1",))
    args = parser.parse_args(["--listen", "tcp/127.0.0.1:2", "--listen", "tcp/127.0.0.1:3"])
    out = settings_from_args(base, args)
    assert out.listen == ("tcp/127.0.0.1:2", "tcp/127.0.0.1:3")
    assert out.connect == base.connect
    with pytest.raises(ConfigError, match="--connect"):
        settings_from_args(base, parser.parse_args(["--connect", "nowhere"]))


def test_keys_and_parsing() -> None:
    k = keys("mpm", "mill")
    assert k.cv("LOAD") == "mpm/mill/cv/LOAD"
    assert k.signal("mv", "CFF") == "mpm/mill/mv/CFF"
    assert k.signal_pattern("sp") == "mpm/mill/sp/*"
    assert (k.model, k.approved, k.events) == (
        "mpm/mill/model",
        "mpm/mill/model/approved",
        "mpm/mill/model/events",
    )
    assert k.history == "mpm/mill/history"
    assert k.alive_controller == "mpm/mill/alive/controller"
    assert parse_signal_key("mpm/mill/cv/LOAD") == ("mill", "cv", "LOAD")
    assert parse_signal_key("mpm/mill/model/approved") is None
    assert parse_signal_key("other/mill/cv/LOAD") is None
    for bad in ("a/b", "*", ""):
        with pytest.raises(ConfigError):
            keys("mpm", bad)
    with pytest.raises(ValueError, match="kind"):
        k.signal("xx", "CFF")


def test_two_sessions_exchange_samples_in_order() -> None:
    """A listening and a connecting session on loopback: reliable, blocking, stamped puts."""
    endpoint = free_endpoint()
    got: queue.Queue[tuple[str, bytes, bool]] = queue.Queue()
    k = keys("mpm", "mill")
    with open_session(peer(listen=endpoint)) as a, open_session(peer(connect=endpoint)) as b:
        sub = b.declare_subscriber(
            k.signal_pattern("cv"),
            lambda s: got.put((str(s.key_expr), s.payload.to_bytes(), s.timestamp is not None)),
        )
        pub = a.declare_publisher(
            k.cv("LOAD"),
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        wait_for(lambda: pub.matching_status.matching, what="subscriber match")
        for n in range(200):
            payload = pl.encode_sample(n, n * 10 / 3600, 0.45 + n * 1e-4)
            pub.put(payload, timestamp=a.new_timestamp())
        received = [got.get(timeout=5.0) for _ in range(200)]
        sub.undeclare()
    assert all(key == "mpm/mill/cv/LOAD" and stamped for key, _, stamped in received)
    seqs = [pl.decode_sample(p, "LOAD").seq for _, p, _ in received]
    assert seqs == list(range(200))


def test_open_session_reports_a_bad_endpoint() -> None:
    with pytest.raises(ConfigError, match="zenoh"):
        open_session(ZenohSettings(listen=("nosuchproto/127.0.0.1:1",)))
