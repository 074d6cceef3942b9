"""Deployment commands: ``mpm router``, ``mpm router-config`` and ``mpm certs``.

``mpm router --config FILE`` runs a Zenoh router from a zenohd JSON5 file in this
process; ``mpm router-config {dev,site,central}`` writes such a file for a site's plants
and identities; ``mpm certs DIR`` makes a *test* CA and certificates to try the secured
configurations. Each is added to the main parser with one ``add_*_command`` call.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from types import FrameType

from monitor.errors import ConfigError

__all__ = ["add_certs_command", "add_router_command", "add_router_config_command"]

_Sub = argparse._SubParsersAction


def add_router_command(subparsers: _Sub[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    """Add ``router``: a router-mode Zenoh session from a zenohd JSON5 file."""
    parser = subparsers.add_parser(
        "router",
        help="run a Zenoh router from a zenohd JSON5 configuration",
        description=(
            "Open a router-mode Zenoh session from the same JSON5 file zenohd -c takes "
            "(TLS, user/password and access control apply; zenohd plugins do not load). "
            "Prints one JSON 'ready' line on stdout, serves until SIGINT or SIGTERM."
        ),
    )
    parser.add_argument("--config", required=True, help="router configuration (JSON5)")
    parser.add_argument(
        "-l", "--listen", action="append", default=[], help="replace listen endpoints"
    )
    parser.add_argument(
        "-e", "--connect", action="append", default=[], help="replace connect endpoints"
    )
    parser.add_argument(
        "--cfg",
        action="append",
        default=[],
        metavar="KEY:VALUE",
        help="set one configuration key, as zenohd --cfg (VALUE is JSON5)",
    )
    parser.set_defaults(func=_run_router)
    return parser


def _run_router(args: argparse.Namespace) -> int:
    from monitor.operations.router import load_router_config, run_router

    config = load_router_config(
        args.config, listen=args.listen, connect=args.connect, overrides=args.cfg
    )
    stop = threading.Event()

    def _stop(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        run_router(config, stop, sys.stdout, label=str(args.config))
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    sys.stderr.write("router stopped\n")
    return 0


def add_router_config_command(
    subparsers: _Sub[argparse.ArgumentParser],
) -> argparse.ArgumentParser:
    """Add ``router-config``: write a dev, site or central router configuration."""
    parser = subparsers.add_parser(
        "router-config",
        help="write a dev, site or central Zenoh router configuration (JSON5)",
        description=(
            "Render a router configuration for this deployment's identities: one "
            "controller subject per --plant, the monitors, approvers and viewers, and the "
            "links between site and central routers. Identities are certificate common "
            "names that are also user names in the router's credentials file."
        ),
    )
    parser.add_argument("kind", choices=["dev", "site", "central"])
    parser.add_argument("--site", default="site-a", help="site name (router.SITE identity)")
    parser.add_argument(
        "--plant", action="append", default=[], help="plant id at this site (repeatable)"
    )
    parser.add_argument(
        "--site-plants",
        action="append",
        default=[],
        metavar="SITE=P1,P2",
        help="central only: a site and its plants (repeatable)",
    )
    parser.add_argument("--monitor", action="append", default=[], help="monitor identity")
    parser.add_argument("--approver", action="append", default=[], help="approver identity")
    parser.add_argument("--viewer", action="append", default=[], help="read-only identity")
    parser.add_argument("--listen", action="append", default=[], help="listen endpoint")
    parser.add_argument(
        "--central", action="append", default=None, help="site only: central router endpoint"
    )
    parser.add_argument("--standalone", action="store_true", help="site only: no central link")
    parser.add_argument("--certs-dir", default="/etc/mpm/certs", help="certificate directory")
    parser.add_argument(
        "--credentials", default="/etc/mpm/zenoh/credentials.txt", help="user:password file"
    )
    parser.add_argument("--prefix", default="mpm", help="key prefix")
    parser.add_argument("--out", help="write here instead of stdout")
    parser.set_defaults(func=_run_router_config)
    return parser


def _run_router_config(args: argparse.Namespace) -> int:
    from monitor.operations.router_config import render_json5, router_config

    sites: dict[str, list[str]] | None = None
    if args.site_plants:
        sites = {}
        for item in args.site_plants:
            name, sep, plants = item.partition("=")
            if not sep or not name or not plants:
                raise ConfigError(f"--site-plants {item!r}: expected SITE=P1,P2")
            sites[name] = [p for p in plants.split(",") if p]
    central = [] if args.standalone else (args.central or ["tls/central.example.org:7447"])
    try:
        config = router_config(
            args.kind,
            prefix=args.prefix,
            site=args.site,
            plants=args.plant or ["mill"],
            monitors=args.monitor or ["monitor-1", "monitor-2"],
            approvers=args.approver or ["approver"],
            viewers=args.viewer or ["viewer"],
            sites=sites,
            listen=args.listen or None,
            central=central,
            certs_dir=args.certs_dir,
            credentials=args.credentials,
        )
    except ValueError as exc:
        raise ConfigError(f"router-config: {exc}") from exc
    header = (
        f"Zenoh router configuration ({args.kind}) for mpm-monitor, written by\n"
        f"`mpm router-config {args.kind}`; re-run it with this site's --plant, --monitor,\n"
        "--approver, --viewer, --central (see `mpm router-config --help`) rather than\n"
        "editing the access control by hand. Run with `mpm router --config FILE` or\n"
        "`zenohd -c FILE`. Identities are certificate common names that are also user\n"
        "names in the credentials file; everything not allowed below is denied."
    )
    text = render_json5(config, header)
    if args.out:
        Path(args.out).write_text(text)
        sys.stderr.write(f"wrote {args.out}\n")
    else:
        sys.stdout.write(text)
    return 0


def add_certs_command(subparsers: _Sub[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    """Add ``certs``: a TEST CA and certificates for trying the secured routers."""
    parser = subparsers.add_parser(
        "certs",
        help="make a TEST certificate authority and certificates (never for production)",
        description=(
            "Write DIR/ca.pem, DIR/ca.key and DIR/NAME.pem, DIR/NAME.key for each identity, "
            "signed by a throw-away test CA. For trying the secured configurations only: "
            "a site uses certificates from its own PKI."
        ),
    )
    parser.add_argument("directory", help="output directory (created)")
    parser.add_argument(
        "--name", action="append", default=[], help="certificate common name (repeatable)"
    )
    parser.add_argument(
        "--host", action="append", default=[], help="DNS name or IP for the SAN (repeatable)"
    )
    parser.add_argument("--days", type=int, default=30, help="validity in days")
    parser.set_defaults(func=_run_certs)
    return parser


def _run_certs(args: argparse.Namespace) -> int:
    from monitor.operations.certs import DEFAULT_HOSTS, DEFAULT_NAMES, make_test_certs

    try:
        written = make_test_certs(
            args.directory,
            names=args.name or DEFAULT_NAMES,
            hosts=args.host or DEFAULT_HOSTS,
            days=args.days,
        )
    except ValueError as exc:
        raise ConfigError(f"certs: {exc}") from exc
    for name, path in written.items():
        sys.stdout.write(f"{name}\t{path}\n")
    sys.stderr.write(
        "TEST certificates: the CA key is in the same directory; never use them in production\n"
    )
    return 0
