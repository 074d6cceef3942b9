"""CLI of the live monitor: ``mpm monitor`` (the daemon) and ``mpm status`` (its health).

Also the options both these and the gate's commands (:mod:`monitor.cli.gate`)
take: ``--state-dir`` and the Zenoh settings. Heavy modules are imported inside the
commands so ``mpm --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

__all__ = ["add_monitor_command", "add_state_dir", "state_dir", "zenoh_config"]


def state_dir(args: argparse.Namespace) -> Path:
    """The store's directory: ``--state-dir``, else the user's data directory."""
    from monitor.store.database import default_state_dir

    return Path(args.state_dir) if args.state_dir else default_state_dir()


def add_state_dir(p: argparse.ArgumentParser) -> None:
    """The ``--state-dir`` option."""
    p.add_argument(
        "--state-dir", help="directory of the monitor's SQLite store (default: user data dir)"
    )


def zenoh_config(args: argparse.Namespace) -> Any:
    """``(config, Zenoh settings)`` from ``--config`` and the Zenoh options."""
    from monitor.cli.zenoh_options import settings_from_args
    from monitor.config import load_config

    config = load_config(args.config)
    return config, settings_from_args(config.zenoh, args)


# -- mpm monitor / mpm status -------------------------------------------------------------


def _cmd_monitor(args: argparse.Namespace) -> int:
    from monitor.store.lock import StateDirLock

    # First, before the heavy imports: a second monitor on a held directory is told at once.
    lock = StateDirLock(
        state_dir(args), group=args.group if args.member else None, member=args.member
    )
    lock.acquire()
    from dataclasses import replace

    from monitor.review.options import review_sink
    from monitor.runtime.daemon import Daemon
    from monitor.runtime.sinks import JsonLinesSink
    from monitor.store.database import Store
    from monitor.wire.transport import open_session

    config, settings = zenoh_config(args)
    config = replace(config, zenoh=settings)
    if args.analysis_workers is not None:
        config = replace(
            config, monitor=replace(config.monitor, analysis_workers=args.analysis_workers)
        )
    plants = args.plants or config.monitor.plants
    stop = threading.Event()
    signalled: list[float] = []  # when the first signal arrived (monotonic s)

    def on_signal(*_: Any) -> None:
        if not signalled:
            signalled.append(time.monotonic())
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    # A file-size limit reached must fail the write (the store keeps it for later), not
    # kill the daemon (SIGXFSZ's default action).
    if hasattr(signal, "SIGXFSZ"):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    monitor_id = ""
    sink = JsonLinesSink(sys.stdout)
    review = review_sink(args, config)  # --rrd / --rerun: None when not asked for
    try:
        with Store(state_dir(args)) as store, open_session(settings) as session:
            membership = None
            if args.member:
                from monitor.runtime.membership import Membership

                membership = Membership(
                    session, args.member, prefix=settings.prefix, group=args.group
                )
            daemon = Daemon(
                session,
                config,
                store,
                plants=plants,
                auto_approve=args.auto_approve,
                sinks=[sink] if review is None else [sink, review],
                membership=membership,
            )
            if membership is not None:
                membership.on_change = lambda _members: daemon.events.put(("members", ""))
                membership.start()
            if review is not None:
                review.attach(daemon)
            daemon.start()
            monitor_id = daemon.id
            lock.name_monitor(daemon.id)
            sink.write(
                {
                    "event": "ready",
                    "plants": plants,
                    "monitor": daemon.id,
                    "state_dir": str(store.dir),
                    "auto_approve": args.auto_approve,
                    "member": args.member,
                    "group": args.group if args.member else None,
                    "rrd": (
                        str(args.rrd.with_name(f"{args.rrd.stem}.PLANT.dayNNNN.rrd"))
                        if args.rrd
                        else None
                    ),
                }
            )
            try:
                daemon.run(stop)
            finally:
                daemon.close()
                if membership is not None:
                    membership.close()
    finally:
        if review is not None:
            review.close()
        for s, h in previous.items():
            signal.signal(s, h)
        if monitor_id:
            # What the daemon controls of its 2 s bound: signal -> state flushed, store and
            # session closed (the process exit after it is the interpreter's and the OS's).
            took = round(time.monotonic() - signalled[0], 3) if signalled else None
            sink.write({"event": "stopped", "monitor": monitor_id, "shutdown_s": took})
    # Everything is closed and flushed (store, tokens, session, and the recording, whose
    # footer ``disconnect`` writes); skip the interpreter's module teardown, which took
    # 0.3-1 s on a loaded machine, so the daemon stops within its 2 s bound.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _cmd_status(args: argparse.Namespace) -> int:
    import zenoh

    from monitor.wire.transport import open_session

    _config, settings = zenoh_config(args)
    found: list[dict[str, Any]] = []
    monitors: list[str] = []
    with open_session(settings) as session:
        deadline = time.monotonic() + args.timeout
        while True:
            replies = session.get(  # returns once every monitor reached has answered
                f"{settings.prefix}/{args.plants}/monitor/health",
                timeout=max(deadline - time.monotonic(), 0.5),
                consolidation=zenoh.ConsolidationMode.NONE,
            )
            found = [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
            if found or time.monotonic() > deadline:
                break
            time.sleep(0.1)
        if not found:  # is any monitor there at all (one serving no plant yet)?
            tokens = session.liveliness().get(f"{settings.prefix}/@monitors/*", timeout=1.0)
            monitors = sorted(
                str(r.ok.key_expr).rsplit("/", 1)[-1] for r in tokens if r.ok is not None
            )
    # One line per plant and monitor (a reply that reached the asker twice counts once).
    by_monitor = {(h["plant"], (h.get("monitor") or {}).get("id", "")): h for h in found}
    found = [by_monitor[k] for k in sorted(by_monitor)]
    if args.json:
        print(json.dumps(found, indent=2))
        return 0 if found else 1
    if not found:
        print(_nobody_serves(monitors, args.plants), file=sys.stderr)
        return 1
    for h in found:
        print(status_line(h))
        store = h.get("store") or {}
        if store.get("state") == "degraded":
            print(
                f"  store DEGRADED: {store['queued']} writes held in memory "
                f"({store['queued_proposals']} proposals), retrying: {store['error']}"
            )
        if (faults := pool_line(h)) is not None:
            print(faults)
        if h.get("conflicts"):
            print(f"  conflicts: {h['conflicts']} samples differ from the values held")
    return 0


def _nobody_serves(monitors: list[str], plants: str) -> str:
    if not monitors:
        return "no monitor answered (none is running on this bus)"
    which = "plant" if plants == "*" else f"plant matching {plants!r}"
    return (
        f"{len(monitors)} monitor{'s' if len(monitors) > 1 else ''} running "
        f"({', '.join(monitors)}) but serving no {which} yet: is a simulator or "
        "controller publishing?"
    )


def _workers(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return n


def pool_line(h: dict[str, Any]) -> str | None:
    """The analysis workers' faults, when there were any (None otherwise)."""
    w = h.get("analysis_workers") or {}
    if not w.get("workers_lost"):
        return None
    return (
        f"  analysis workers lost: {w['workers_lost']} (replaced); analyses retried "
        f"{w['analyses_retried']}, failed {w['analyses_failed']}"
    )


def status_line(h: dict[str, Any]) -> str:
    """One plant's health in one line, naming the monitor that serves it."""
    v = h.get("last_verdict") or {}
    drops = ", ".join(f"{k} {n}" for k, n in h["dropped"].items() if n) or "none"
    m = h.get("monitor") or {}
    who = (
        f" [monitor {m.get('id')}, pid {m.get('pid')} on {m.get('host')}, "
        f"state dir {m.get('state_dir')}]"
        if m
        else ""
    )
    lag = "-" if h.get("lag_s") is None else f"{h['lag_s']:.2f}"
    values = f" ({h['values_in']} values)" if "values_in" in h else ""
    return (
        f"{h['plant']}{who}: model v{h['model_version']}, samples {h['samples_in']}{values}, "
        f"dropped {drops}, gaps {h['gaps']}, analyses {h['analyses_run']}, "
        f"last verdict {v.get('flagged', '-')} at {v.get('t_h', '-')} h, "
        f"publisher {'alive' if h['publisher_alive'] else 'gone'}, lag {lag} s"
    )


def add_monitor_command(subparsers: Any) -> None:
    """``mpm monitor`` and ``mpm status``."""
    from monitor.cli.zenoh_options import add_zenoh_arguments
    from monitor.review.options import add_review_arguments

    p = subparsers.add_parser("monitor", help="run the monitor daemon")
    p.add_argument("--config", help="mpm.toml overriding the bundled defaults")
    p.add_argument("--plants", help="plant ids to serve, a key expression chunk (default '*')")
    add_state_dir(p)
    add_zenoh_arguments(p)
    p.add_argument(
        "--auto-approve",
        action="store_true",
        help="approve the first pending proposal through the gate (demo only)",
    )
    p.add_argument(
        "--member",
        help="share the plants with the other monitors of --group (this monitor's unique name)",
    )
    p.add_argument("--group", default="default", help="monitor group for --member (default)")
    p.add_argument(
        "--analysis-workers",
        type=_workers,
        metavar="N",
        help="analysis processes (default [monitor] analysis_workers; 0: one thread)",
    )
    add_review_arguments(p, per_plant=True)
    p.set_defaults(func=_cmd_monitor)

    s = subparsers.add_parser("status", help="health of every plant a monitor serves")
    s.add_argument("--config", help="mpm.toml overriding the bundled defaults")
    s.add_argument("--plants", default="*", help="plant ids (key expression chunk)")
    s.add_argument("--json", action="store_true", help="print JSON")
    s.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for an answer")
    add_zenoh_arguments(s)
    s.set_defaults(func=_cmd_status)
