"""CLI of the live monitor: ``mpm monitor``, ``mpm status`` and the gate commands.

``mpm proposals``, ``mpm show``, ``mpm approve`` and ``mpm reject`` work on the store
under ``--state-dir`` (default: the user's data directory); ``mpm approve`` also puts
the approved model on the bus, after checking that a controller listens for it.
Heavy modules are imported inside the commands so ``mpm --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

__all__ = ["add_gate_command", "add_monitor_command"]


def _state_dir(args: argparse.Namespace) -> Path:
    from monitor.service.store import default_state_dir

    return Path(args.state_dir) if args.state_dir else default_state_dir()


def _add_state_dir(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--state-dir", help="directory of the monitor's SQLite store (default: user data dir)"
    )


def _zenoh(args: argparse.Namespace) -> Any:
    from monitor.config import load_config
    from monitor.service.transport import settings_from_args

    config = load_config(args.config)
    return config, settings_from_args(config.zenoh, args)


# -- mpm monitor / mpm status -------------------------------------------------------------


def _cmd_monitor(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from monitor.review.options import review_sink
    from monitor.service.daemon import Daemon
    from monitor.service.sinks import JsonLinesSink
    from monitor.service.store import Store
    from monitor.service.transport import open_session

    config, settings = _zenoh(args)
    config = replace(config, zenoh=settings)
    plants = args.plants or config.monitor.plants
    stop = threading.Event()
    signalled: list[float] = []  # when the first signal arrived (monotonic s)

    def on_signal(*_: Any) -> None:
        if not signalled:
            signalled.append(time.monotonic())
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    monitor_id = ""
    sink = JsonLinesSink(sys.stdout)
    review = review_sink(args, config)  # --rrd / --rerun: None when not asked for
    try:
        with Store(_state_dir(args)) as store, open_session(settings) as session:
            membership = None
            if args.member:
                from monitor.service.membership import Membership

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
            sink.write(
                {
                    "event": "ready",
                    "plants": plants,
                    "monitor": daemon.id,
                    "state_dir": str(store.dir),
                    "auto_approve": args.auto_approve,
                    "member": args.member,
                    "group": args.group if args.member else None,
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

    from monitor.service.transport import open_session

    _config, settings = _zenoh(args)
    found: list[dict[str, Any]] = []
    with open_session(settings) as session:
        deadline = time.monotonic() + args.timeout
        while True:
            replies = session.get(
                f"{settings.prefix}/{args.plants}/monitor/health",
                timeout=min(args.timeout, 2.0),
                consolidation=zenoh.ConsolidationMode.NONE,
            )
            found = [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
            if found or time.monotonic() > deadline:
                break
            time.sleep(0.1)
    found.sort(key=lambda h: h["plant"])
    if args.json:
        print(json.dumps(found, indent=2))
        return 0 if found else 1
    if not found:
        print("no monitor answered", file=sys.stderr)
        return 1
    for h in found:
        v = h.get("last_verdict") or {}
        drops = ", ".join(f"{k} {n}" for k, n in h["dropped"].items() if n) or "none"
        print(
            f"{h['plant']}: model v{h['model_version']}, samples {h['samples_in']}, "
            f"dropped {drops}, gaps {h['gaps']}, analyses {h['analyses_run']}, "
            f"last verdict {v.get('flagged', '-')} at {v.get('t_h', '-')} h, "
            f"publisher {'alive' if h['publisher_alive'] else 'gone'}, lag {h['lag_s']} s"
        )
    return 0


def add_monitor_command(subparsers: Any) -> None:
    """``mpm monitor`` and ``mpm status``."""
    from monitor.review.options import add_review_arguments
    from monitor.service.transport import add_zenoh_arguments

    p = subparsers.add_parser("monitor", help="run the monitor daemon")
    p.add_argument("--config", help="mpm.toml overriding the bundled defaults")
    p.add_argument("--plants", help="plant ids to serve, a key expression chunk (default '*')")
    _add_state_dir(p)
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
    add_review_arguments(p)
    p.set_defaults(func=_cmd_monitor)

    s = subparsers.add_parser("status", help="health of every plant a monitor serves")
    s.add_argument("--config", help="mpm.toml overriding the bundled defaults")
    s.add_argument("--plants", default="*", help="plant ids (key expression chunk)")
    s.add_argument("--json", action="store_true", help="print JSON")
    s.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for an answer")
    add_zenoh_arguments(s)
    s.set_defaults(func=_cmd_status)


# -- the gate ------------------------------------------------------------------------------


def _cmd_proposals(args: argparse.Namespace) -> int:
    from monitor.service.store import Store

    with Store(_state_dir(args)) as store:
        rows = store.proposals(plant=args.plant, all_states=args.all)
        if args.json:
            print(json.dumps([p.as_dict() for p in rows], indent=2))
            return 0
        if not rows:
            print("no proposals" if args.all else "no pending proposals")
        for p in rows:
            print(
                f"{p.id}  {p.plant}  {p.state:8s}  against v{p.base_version}  "
                f"elements {','.join(p.flagged)}  at {p.t_h:.2f} h  findings {p.findings}"
            )
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    from monitor.config import load_config
    from monitor.service.gate import predicted_effect
    from monitor.service.store import Store

    with Store(_state_dir(args)) as store:
        p = store.proposal(args.id)
        evidence = store.evidence(p.id)
        audit = store.decisions(p.id)
    base = p.base_model["model"]["elements"]
    params = {
        n: {"before": base[n], "after": {k: e[k] for k in ("k", "a", "th")}, "se": e["se"]}
        for n, e in p.elements.items()
    }
    out: dict[str, Any] = {
        **p.as_dict(),
        "parameters": params,
        "evidence": evidence[-1] if evidence else None,
        "evidence_windows": [e["window_to_seq"] for e in evidence],
        "audit": audit,
    }
    if not args.no_effect:
        out["predicted_effect"] = predicted_effect(p, load_config(args.config).controller)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"proposal {p.id} for {p.plant}: {p.state}, against model version {p.base_version}")

    def fmt(x: Any) -> str:
        return "-" if x is None else f"{x:.4g}"

    for n, v in params.items():
        b, a, se = v["before"], v["after"], v["se"]
        print(
            "  "
            + f"{n}: "
            + ", ".join(
                f"{p} {b[p]:.6g} -> {a[p]:.6g} (se {fmt(se.get(p))})" for p in ("k", "a", "th")
            )
        )
    if evidence:
        det = evidence[-1]["detection"]
        for n in p.flagged:
            el = det.get("elements", {}).get(n, {})
            print(f"  evidence {n}: score {fmt(el.get('score'))}, bound {fmt(el.get('bound'))}")
    if "predicted_effect" in out:
        e = out["predicted_effect"]
        print(
            f"  LOAD step settling: current controller {fmt(e['current_controller_h'])} h, "
            f"redesigned {fmt(e['redesigned_controller_h'])} h ({e['meaning']})"
        )
    for d in audit:
        print(
            f"  {time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime(d['at']))}Z {d['action']} "
            f"by {d['who']}: {d['note']}"
        )
    return 0


def _controller_answer(answers: Any, proposal_id: str, timeout: float) -> Any:
    """The first controller event about ``proposal_id`` within ``timeout`` s, else ``None``."""
    from monitor.service.payload import PayloadError, decode_event

    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        try:
            raw = answers.get(timeout=left)
        except queue.Empty:
            return None
        try:
            event = decode_event(raw)
        except PayloadError:
            continue
        if event.proposal_id == proposal_id:
            return event
    return None


def _cmd_approve(args: argparse.Namespace) -> int:
    import zenoh

    from monitor.service import gate
    from monitor.service.daemon import approved_message
    from monitor.service.payload import encode_approved
    from monitor.service.store import Store, StoreError
    from monitor.service.transport import keys, open_session

    config, settings = _zenoh(args)
    # On a secured bus the name defaults to the Zenoh user the router authenticates.
    who = gate.approver_identity(config.monitor.approver or settings.user or "")
    with Store(_state_dir(args)) as store:
        p = store.proposal(args.id)
        if p.state != "pending":
            # Refused before touching the bus; gate.approve records the attempt.
            gate.approve(store, p.id, who=who, note=args.note, publish=lambda *_: None)
        with open_session(settings) as session:
            # A Queue: a timed SimpleQueue.get interrupted by a signal can hang (CPython 3.11).
            answers: queue.Queue[bytes] = queue.Queue()
            listener = None
            if args.confirm:  # the controller's applied/refused event for this proposal
                listener = session.declare_subscriber(
                    keys(settings.prefix, p.plant).events,
                    lambda s: answers.put(s.payload.to_bytes()),
                )
            pub = session.declare_publisher(
                keys(settings.prefix, p.plant).approved,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            deadline = time.monotonic() + args.timeout
            while not pub.matching_status.matching:  # type: ignore[attr-defined]
                if time.monotonic() > deadline:
                    raise StoreError(
                        f"no controller listens on {keys(settings.prefix, p.plant).approved} "
                        f"(waited {args.timeout} s); proposal {p.id} left pending"
                    )
                time.sleep(0.02)

            def publish(proposal: Any, who_: str, note: str) -> None:
                pub.put(encode_approved(approved_message(proposal, who_, note)))

            approved = gate.approve(store, p.id, who=who, note=args.note, publish=publish)
            pub.undeclare()
            answer = _controller_answer(answers, p.id, args.timeout) if listener else None
    print(f"approved {approved.id} for {approved.plant} by {who}; published on the bus")
    if args.confirm:
        if answer is None:
            print(
                f"no answer from the controller of {approved.plant} within {args.timeout} s: "
                "was the approval dropped (an identity the router does not let approve)?",
                file=sys.stderr,
            )
            return 1
        print(f"controller: {answer.kind} (version {answer.version}): {answer.reason}")
        return 0 if answer.kind == "applied" else 1
    return 0


def _cmd_reject(args: argparse.Namespace) -> int:
    from monitor.config import load_config
    from monitor.service import gate
    from monitor.service.store import Store

    config = load_config(args.config)
    who = gate.approver_identity(config.monitor.approver or config.zenoh.user or "")
    with Store(_state_dir(args)) as store:
        p = gate.reject(store, args.id, who=who, note=args.note)
    print(f"rejected {p.id} for {p.plant} by {who}")
    return 0


def add_gate_command(subparsers: Any) -> None:
    """``mpm proposals``, ``mpm show``, ``mpm approve``, ``mpm reject``."""
    from monitor.service.transport import add_zenoh_arguments

    p = subparsers.add_parser("proposals", help="proposals of the monitor (pending by default)")
    p.add_argument("--plant", help="only this plant")
    p.add_argument("--all", action="store_true", help="every state, not only pending")
    p.add_argument("--json", action="store_true", help="print JSON")
    _add_state_dir(p)
    p.set_defaults(func=_cmd_proposals)

    s = subparsers.add_parser("show", help="one proposal: parameters, evidence, predicted effect")
    s.add_argument("id")
    s.add_argument("--json", action="store_true", help="print JSON")
    s.add_argument("--config", help="mpm.toml (controller settings for the predicted effect)")
    s.add_argument("--no-effect", action="store_true", help="skip the predicted step responses")
    _add_state_dir(s)
    s.set_defaults(func=_cmd_show)

    for name, func, what in (
        ("approve", _cmd_approve, "approve a pending proposal and send it to the controller"),
        ("reject", _cmd_reject, "reject a pending proposal"),
    ):
        a = subparsers.add_parser(name, help=what)
        a.add_argument("id")
        a.add_argument("--note", default="", help="why (kept in the audit trail)")
        a.add_argument("--config", help="mpm.toml overriding the bundled defaults")
        _add_state_dir(a)
        if name == "approve":
            add_zenoh_arguments(a)
            a.add_argument(
                "--timeout", type=float, default=5.0, help="seconds to wait for the controller"
            )
            a.add_argument(
                "--confirm",
                action="store_true",
                help="wait for the controller's applied/refused answer; exit 1 without one",
            )
        a.set_defaults(func=func)
