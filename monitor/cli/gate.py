"""CLI of the approval gate: ``mpm proposals``, ``mpm show``, ``mpm approve``, ``mpm reject``.

They work on the monitor's store under ``--state-dir`` (default: the user's data
directory); ``mpm approve`` also puts the approved model on the bus, after checking that
a controller listens for it. Heavy modules are imported inside the commands so
``mpm --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time
from typing import Any

from monitor.cli.service import add_state_dir, state_dir, zenoh_config

__all__ = ["add_gate_command"]


def _cmd_proposals(args: argparse.Namespace) -> int:
    from monitor.store.database import DB_NAME, Store

    deadline = time.monotonic() + (args.wait or 0.0)
    path = state_dir(args) / DB_NAME
    while not path.exists() and time.monotonic() < deadline:  # --wait: for the monitor
        time.sleep(0.25)
    if not path.exists():  # read-only: nothing is created here
        if args.json:
            print("[]")
        elif not args.quiet:
            print(f"no proposals (no store in {state_dir(args)} yet)")
        return 1 if args.quiet else 0
    with Store(state_dir(args), readonly=True) as store:
        rows = store.proposals(plant=args.plant, all_states=args.all)
        while not rows and time.monotonic() < deadline:  # --wait: until one is filed
            time.sleep(0.25)
            rows = store.proposals(plant=args.plant, all_states=args.all)
        if args.quiet:
            print("\n".join(p.id for p in rows))
            return 0 if rows else 1
        if args.json:
            print(json.dumps([p.as_dict() for p in rows], indent=2))
            return 0
        if not rows:
            print("no proposals" if args.all else "no pending proposals")
        for p in rows:
            print(
                f"{p.id}  {p.plant}  {p.state:8s}  against v{p.base_version}  "
                f"elements {','.join(p.flagged)}  at {p.t_h:.2f} h  findings {p.findings}  "
                f"run {p.run_id or '-'}"
            )
    return 0


def _signature(store: Any, pid: str, config: Any) -> dict[str, Any]:
    """Who signed proposal ``pid``, as the gate will check it (or why it cannot)."""
    from monitor.operations.keys import trust_for
    from monitor.store.signatures import proposal_envelope
    from monitor.wire.approvals import ApprovalRejected, open_proposal
    from monitor.wire.signing import envelope_fields

    envelope = proposal_envelope(store, pid)
    if envelope is None:
        return {"trusted": False, "reason": "no monitor signed this proposal"}
    try:
        open_proposal(envelope, trust_for(config.zenoh))
    except ApprovalRejected as err:
        return {"trusted": False, "reason": str(err)}
    return {"trusted": True, "key_id": envelope_fields(envelope).get("key_id")}


def _cmd_show(args: argparse.Namespace) -> int:
    from monitor.cli.plans import plan_command

    if (done := plan_command(args, "show")) is not None:  # a plan id: the plan's gate
        return done
    from monitor.config import load_config
    from monitor.gate.approval import predicted_effect
    from monitor.store.database import Store

    config = load_config(args.config)
    with Store(state_dir(args), readonly=True) as store:
        p = store.proposal(args.id)
        evidence = store.evidence(p.id)
        audit = store.decisions(p.id)
        signature = _signature(store, p.id, config)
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
        "signature": signature,
    }
    if not args.no_effect:
        out["predicted_effect"] = predicted_effect(p, config.controller)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    run = f" of run {p.run_id}" if p.run_id else ""
    print(f"proposal {p.id} for {p.plant}: {p.state}, against model version {p.base_version}{run}")
    if signature["trusted"]:
        print(f"  signed by the trusted monitor key {signature['key_id']}")
    else:
        print(f"  NOT approvable: {signature['reason']}")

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


def _controller_answer(answers: Any, proposal_id: str, timeout: float, trust: Any) -> Any:
    """The first controller event about ``proposal_id`` within ``timeout`` s whose
    signature verifies, else ``None``."""
    from monitor.wire.payload import PayloadError, decode_event
    from monitor.wire.signing import SignatureRejected, unseal

    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        try:
            raw = answers.get(timeout=left)
        except queue.Empty:
            return None
        try:
            event = decode_event(unseal("event", raw, trust).body)
        except (PayloadError, SignatureRejected):
            continue
        if event.proposal_id == proposal_id:
            return event
    return None


def _cmd_approve(args: argparse.Namespace) -> int:
    from monitor.cli.plans import plan_command

    if (done := plan_command(args, "approve")) is not None:  # a plan id: the plan's gate
        return done
    import zenoh

    from monitor.gate import approval as gate
    from monitor.gate.export import export_approved
    from monitor.operations.keys import signer_for, trust_for
    from monitor.store.database import Store, StoreError
    from monitor.wire.transport import keys, open_session

    config, settings = zenoh_config(args)
    # On a secured bus the name defaults to the Zenoh user the router authenticates.
    who = gate.approver_identity(config.monitor.approver or settings.user or "")
    trust = trust_for(settings)
    checks: dict[str, Any] = {
        "who": who,
        "note": args.note,
        "large": args.large,
        "signer": signer_for(settings, "approval"),
        "trust": trust,
        "max_change_factor": config.max_change_factor,
        "horizon_steps": config.controller.prediction_horizon,
    }
    with Store(state_dir(args)) as store:
        p = store.proposal(args.id)
        if p.state != "pending":
            # Refused before touching the bus; gate.approve records the attempt.
            gate.approve(store, p.id, **checks, publish=lambda *_: None)
        # Everything the controller checks, checked (and a refusal recorded) before the bus.
        gate.signed_bundle(store, p, **checks)
        if args.no_bus:  # a controller we do not drive: the model file is the hand-over
            if not args.model_dir:
                raise StoreError("--no-bus needs --model-dir (where the approved model goes)")
            sent: list[bytes] = []
            approved = gate.approve(
                store, p.id, **checks, publish=lambda _proposal, raw: sent.append(raw)
            )
            path = export_approved(store, p.id, args.model_dir, sent[0])
            print(f"approved {approved.id} for {approved.plant} by {who}; model file {path}")
            return 0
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

            published: list[bytes] = []

            def publish(_proposal: Any, raw: bytes) -> None:
                pub.put(raw)
                published.append(raw)

            approved = gate.approve(store, p.id, **checks, publish=publish)
            pub.undeclare()
            if args.model_dir:
                print(f"model file {export_approved(store, p.id, args.model_dir, published[0])}")
            answer = _controller_answer(answers, p.id, args.timeout, trust) if listener else None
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
    from monitor.cli.plans import plan_command

    if (done := plan_command(args, "reject")) is not None:  # a plan id: the plan's gate
        return done
    from monitor.config import load_config
    from monitor.gate import approval as gate
    from monitor.store.database import Store

    config = load_config(args.config)
    who = gate.approver_identity(config.monitor.approver or config.zenoh.user or "")
    with Store(state_dir(args)) as store:
        p = gate.reject(store, args.id, who=who, note=args.note)
        audit = store.decisions(p.id)
    if args.json:
        print(json.dumps({**p.as_dict(), "audit": audit}, indent=2))
        return 0
    print(f"rejected {p.id} for {p.plant} by {who}")
    return 0


def _seconds(text: str) -> float:
    """A ``--wait`` value: seconds, finite and >= 0."""
    import math

    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected a number of seconds >= 0, got {text!r}")
    return value


def add_gate_command(subparsers: Any) -> None:
    """``mpm proposals``, ``mpm show``, ``mpm approve``, ``mpm reject``."""
    from monitor.cli.zenoh_options import add_zenoh_arguments

    p = subparsers.add_parser("proposals", help="proposals of the monitor (pending by default)")
    p.add_argument("--plant", help="only this plant")
    p.add_argument("--all", action="store_true", help="every state, not only pending")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument(
        "-q", "--quiet", action="store_true", help="only the ids, one a line (exit 1 if none)"
    )
    p.add_argument(
        "--wait",
        type=_seconds,
        metavar="S",
        help="wait up to S seconds for a proposal to list (scripts, walk-throughs)",
    )
    add_state_dir(p)
    p.set_defaults(func=_cmd_proposals)

    s = subparsers.add_parser("show", help="one proposal: parameters, evidence, predicted effect")
    s.add_argument("id")
    s.add_argument("--json", action="store_true", help="print JSON")
    s.add_argument("--config", help="mpm.toml (controller settings for the predicted effect)")
    s.add_argument("--no-effect", action="store_true", help="skip the predicted step responses")
    add_state_dir(s)
    s.set_defaults(func=_cmd_show)

    for name, func, what in (
        ("approve", _cmd_approve, "approve a pending proposal and send it to the controller"),
        ("reject", _cmd_reject, "reject a pending proposal"),
    ):
        a = subparsers.add_parser(name, help=what)
        a.add_argument("id")
        a.add_argument("--note", default="", help="why (kept in the audit trail)")
        a.add_argument("--config", help="mpm.toml overriding the bundled defaults")
        add_state_dir(a)
        if name == "reject":
            a.add_argument("--json", action="store_true", help="print the rejected proposal")
        if name == "approve":
            add_zenoh_arguments(a)
            a.add_argument(
                "--timeout", type=float, default=5.0, help="seconds to wait for the controller"
            )
            a.add_argument(
                "--large",
                action="store_true",
                help="the change exceeds [controller] max_change_factor and was confirmed as "
                "large (signed into the approval)",
            )
            a.add_argument(
                "--confirm",
                action="store_true",
                help="wait for the controller's applied/refused answer; exit 1 without one",
            )
            a.add_argument(
                "--model-dir",
                help="also write the approved model file (with its signed approval) here",
            )
            a.add_argument(
                "--no-bus",
                action="store_true",
                help="approve without publishing (a controller not on the bus); needs --model-dir",
            )
        a.set_defaults(func=func)
