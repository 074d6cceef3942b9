"""``mpm demo [SCENARIO]``: the live service end to end, as separate processes.

It starts ``mpm sim SCENARIO --speed max`` and ``mpm monitor --auto-approve`` (and,
with ``--router``, an ``mpm router`` from the development configuration, through which
both then talk as clients); by default they are peers on loopback (multicast scouting
off, free ports). The simulator holds at a plant time after the scenario's last
set-point move until the monitor's first proposal is approved and applied
(``mpm sim --hold-at-h``), so at full speed the second LOAD move still comes after the
redesign. Progress goes to stderr as the children report it (their JSON lines, read
by :mod:`monitor.demo.progress`); every wait is bounded; the children are
stopped on the way out, also on Ctrl-C.

With ``--secure`` the same story runs through a secured router: a trial site with TEST
certificates (:mod:`monitor.operations.trial_site`), mutual TLS, user/password and the
default-deny access control; the simulator, the monitor and the demo's own subscriber
each connect with their own identity, and the proposal is approved by ``mpm approve``
run as the ``approver`` identity (the monitor's identity may not approve).

The LOAD settling "before" and "after" are the study's step-test figures
(:mod:`monitor.demo.figures`); the settling read off the stream after the
second move is reported next to them.
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from monitor.demo.children import Child, ChildError, free_endpoint, stop_all
from monitor.demo.outcome import APPROVAL_REFUSED, DETECTED, Outcome, wait_for_outcome
from monitor.demo.progress import Progress, say
from monitor.demo.routers import approve_as, client_toml, start_router, start_secure_router
from sim.model_messages import message_matrix

__all__ = ["DemoOptions", "run_demo", "settling_text"]

HOLD_AFTER_MOVE_H = 1.0
"""The simulator holds this long after the scenario's last set-point move (h)."""
SECOND_MOVE_AFTER_H = 0.5
"""The second LOAD move comes this long after the redesign (h)."""
TAIL_H = 1.5
"""Plant time run after the second move (h)."""
READY_S, STORY_S, END_S = 20.0, 40.0, 30.0
"""Bounds of the waits: a child's readiness line, detection to redesign, the end (s)."""
STOP_S = 30.0
"""How long a child may take to exit after SIGTERM (s). The monitor first finishes the
before/after step tests of its recording (two closed-loop runs, over 10 s on a loaded
2-core machine), then writes the recording's footer; a SIGKILL would truncate it."""


@dataclass
class DemoOptions:
    """What ``mpm demo`` runs (see ``mpm demo --help``)."""

    scenario: str = "gain-g21"
    router: bool = False
    secure: bool = False
    state_dir: Path | None = None
    rrd: Path | None = None
    config: str | None = None
    plant: str = "mill"


@dataclass
class _Seen:
    """What the demo's own subscriber saw: LOAD and its set-point, with arrival times."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    load: dict[int, float] = field(default_factory=dict)
    sp: dict[int, float] = field(default_factory=dict)
    sp_wall: dict[int, float] = field(default_factory=dict)


def _transport(opts: DemoOptions) -> str:
    if opts.secure:
        return "through a secured mpm router: mTLS, passwords, access control"
    return "through mpm router" if opts.router else "peers on loopback"


def run_demo(opts: DemoOptions) -> dict[str, Any]:
    """Run the demo; the summary object ``--json`` prints."""
    import zenoh

    from monitor.analysis import build_analysis
    from monitor.config import load_config
    from monitor.demo.figures import observed_settling_h, settling_under, study_settling
    from monitor.operations.keys import trust_for
    from monitor.store.database import default_state_dir
    from monitor.wire.payload import decode_model, decode_sample
    from monitor.wire.signing import unseal
    from monitor.wire.transport import keys, open_session
    from sim.model import SAMPLE_TIME_H
    from sim.scenario import load_scenario

    t0 = time.monotonic()
    config = load_config(opts.config)
    build_analysis(config.analysis, source=config.source)  # what the monitor will refuse
    scenario = load_scenario(opts.scenario)
    T = SAMPLE_TIME_H
    last_move = max((c.at_h for c in scenario.setpoints), default=0.0)
    hold_h = last_move + HOLD_AFTER_MOVE_H
    second_h = hold_h + SECOND_MOVE_AFTER_H
    end_h = second_h + TAIL_H
    load_then = scenario.setpoints[-1].values.get("LOAD") if scenario.setpoints else None
    second_value = 0.45 if load_then not in (None, 0.45) else 0.50
    state = Path(opts.state_dir) if opts.state_dir else default_state_dir() / "demo"
    state.mkdir(parents=True, exist_ok=True)
    # Named to the second for people, made unique for two demos started in one second.
    run_dir = Path(tempfile.mkdtemp(prefix=time.strftime("run-%Y%m%dT%H%M%S-"), dir=state))
    # The children sign and verify with keys made on first use: the run's own, unless the
    # configuration or the environment names a key directory.
    os.environ.setdefault("MPM_KEY_DIR", str(run_dir / "keys"))
    rrd = Path(opts.rrd) if opts.rrd else run_dir / "demo.rrd"
    progress = Progress(T)
    figures = ThreadPoolExecutor(1, thread_name_prefix="mpm-demo-figures")

    children: list[Child | None] = []
    seen = _Seen()
    k = keys(config.zenoh.prefix, opts.plant)
    say(
        f"{scenario.name}: sim and monitor as separate processes over Zenoh "
        f"({_transport(opts)}); state in {run_dir}"
    )
    try:
        sim_args = [
            "sim", opts.scenario,
            "--plant", opts.plant, "--speed", "max", "--duration-h", f"{end_h:g}",
            "--hold-at-h", f"{hold_h:g}", "--setpoint", f"{second_h:g}:LOAD={second_value}",
            "--wait-for-subscribers", "--linger",
        ]  # fmt: skip
        mon_args = ["monitor", "--state-dir", str(run_dir), "--rrd", str(rrd)]
        if not opts.secure:
            mon_args.append("--auto-approve")
        site = None
        if opts.secure:
            site, router = start_secure_router(run_dir / "site", opts.plant, READY_S)
            children.append(router)
            sim_args += ["--config", str(site.configs[f"controller.{opts.plant}"])]
            mon_args += ["--config", str(site.configs["monitor-1"])]
            demo_settings = site.settings["viewer"]
        elif opts.router:
            router, hub = start_router(run_dir, READY_S)
            children.append(router)
            toml = str(client_toml(run_dir / "demo-mpm.toml", hub))
            sim_args += ["--config", toml]
            mon_args += ["--config", toml]
            demo_settings = replace(config.zenoh, mode="client", connect=(hub,), listen=())
        else:
            sim_ep = free_endpoint()
            sim_args += ["--listen", sim_ep] + (["--config", opts.config] if opts.config else [])
            mon_args += ["--connect", sim_ep, "--listen", free_endpoint()]
            mon_args += ["--config", opts.config] if opts.config else []
            demo_settings = replace(config.zenoh, connect=(sim_ep,), listen=())
        sim = Child("sim", sim_args, progress.sim)
        children.append(sim)
        sim.wait(lambda i: i.get("event") == "ready", READY_S, "its ready line")
        with open_session(demo_settings) as session:

            def on_sample(sample: zenoh.Sample) -> None:
                try:
                    s = decode_sample(sample.payload.to_bytes())
                except Exception:  # the monitor counts bad samples; the demo ignores them
                    return
                with seen.lock:
                    if str(sample.key_expr).endswith("/cv/LOAD"):
                        seen.load[s.seq] = s.value
                    else:
                        seen.sp[s.seq] = s.value
                        seen.sp_wall[s.seq] = time.monotonic()

            subs = [
                session.declare_subscriber(k.cv("LOAD"), on_sample),
                session.declare_subscriber(k.sp("LOAD"), on_sample),
            ]
            mon = Child("monitor", mon_args, progress.monitor)
            children.append(mon)
            mon.wait(lambda i: i.get("event") == "ready", READY_S, "its ready line")
            outcome = wait_for_outcome(sim, mon, session, k.health, STORY_S)
            if outcome.kind != DETECTED:
                for sub in subs:
                    sub.undeclare()
                return _undetected_report(opts, scenario.name, outcome, run_dir, rrd, t0)
            detected = outcome.verdict
            assert detected is not None
            study_fut = figures.submit(study_settling, scenario, config)
            detect_wall = time.monotonic()
            proposal = mon.wait(
                lambda i: i.get("event") == "proposal" and i.get("created") is True,
                STORY_S,
                "a proposal",
            )
            if site is not None:
                approved = approve_as(site, proposal["id"], run_dir, STORY_S)
            else:
                approved = mon.wait(
                    lambda i: i.get("event") in ("approved", "auto_approve_refused"),
                    STORY_S,
                    "the approval",
                )
            if approved.get("event") == "auto_approve_refused":
                why = f"the gate refused to approve {proposal['id']}: {approved['reason']}"
                return _refused_report(opts, scenario.name, detected, proposal, why, run_dir, t0)
            applied = sim.wait(
                lambda i: i.get("event") in ("applied", "refused"),
                STORY_S,
                "the controller's answer to the approval",
            )
            if applied["event"] != "applied":
                why = f"the controller refused {proposal['id']}: {applied['reason']}"
                return _refused_report(opts, scenario.name, detected, proposal, why, run_dir, t0)
            v2 = applied["version"]
            final = mon.wait(
                lambda i: (
                    i.get("event") == "verdict"
                    and i["model_version"] == v2
                    and i["t_h"] >= second_h + config.monitor.min_response_h - 1e-9
                ),
                END_S,
                f"an analysis on model v{v2} after the second move",
            )
            sim.wait(lambda i: i.get("event") == "done", END_S, "the end of the run")
            model = None
            for reply in session.get(k.model, timeout=5.0):
                if reply.ok is not None:
                    signed = unseal("model", reply.ok.payload.to_bytes(), trust_for(demo_settings))
                    model = decode_model(signed.body)
            for sub in subs:
                sub.undeclare()
        if model is None or model.version != v2:
            raise ChildError(f"mpm sim: {k.model}: no answer with model v{v2}")
        after_fut = figures.submit(settling_under, scenario, message_matrix(model), config)
        verdicts = mon.matching(lambda i: i.get("event") == "verdict")
        models = mon.matching(lambda i: i.get("event") == "model")
    except ChildError as err:
        raise ChildError(_with_tails(str(err), children)) from None
    finally:
        stop_all(children, timeout=STOP_S)
        figures.shutdown(wait=False, cancel_futures=True)
    study = study_fut.result()
    after = after_fut.result()
    files = sorted(str(p) for p in rrd.parent.glob(f"{rrd.stem}.*.rrd"))

    with seen.lock:
        seqs = np.array(sorted(seen.load), dtype=np.int64)
        load = np.array([seen.load[s] for s in seqs.tolist()], dtype=np.float64)
        move_seq = detected.get("last_move_seq")
        move_wall = seen.sp_wall.get(int(move_seq)) if move_seq is not None else None
    observed = None
    if len(seqs):
        t_h = seqs.astype(np.float64) * T
        observed = observed_settling_h(t_h, load, second_h, second_value, sample_time_h=T)
    after_verdicts = [v for v in verdicts if v["model_version"] == v2]
    flagged_after = sorted({e for v in after_verdicts for e in v["flagged"]})
    report: dict[str, Any] = {
        "schema": 1,
        "scenario": scenario.name,
        "plant": opts.plant,
        "transport": "secure-router" if opts.secure else "router" if opts.router else "peer",
        "outcome": DETECTED,
        "detected": detected["flagged"],
        "detected_at_h": detected["t_h"],
        "proposal": {
            "id": proposal["id"],
            "base_version": proposal["base_version"],
            "elements": {
                n: {p: e[p] for p in ("k", "a", "th")} | {"se": e["se"], "before": e["before"]}
                for n, e in proposal["elements"].items()
            },
        },
        "approved": approved.get("event") == "approved",
        "model_versions": [
            {
                "version": m["version"],
                "active_from_seq": m["active_from_seq"],
                "active_from_h": m["active_from_seq"] * T,
                "proposal_id": m["proposal_id"],
            }
            for m in models
        ],
        "load_settling_h": {
            "before": study["mismatch"],
            "after": after,
            "study_nominal": study["nominal"],
            "study_mismatch": study["mismatch"],
            "observed_after_second_move": observed,
            "meaning": "noise-free 10 h LOAD step test (0.45 -> 0.50 at 1 h, band 0.001) of "
            "the scenario's plant under the controller before / after the redesign, as mpm "
            "study computes it; observed_after_second_move: read off the streamed LOAD "
            f"(moving average over 0.05 h) after the move to {second_value} at {second_h:g} h",
        },
        "detection_latency": {
            "plant_h": detected["t_h"] - (move_seq or 0) * T,
            "wall_s": None if move_wall is None else detect_wall - move_wall,
        },
        "second_move": {"at_h": second_h, "LOAD": second_value},
        "analyses": len(verdicts),
        "after_redesign_analyses": len(after_verdicts),
        "after_redesign_flagged": flagged_after,
        "last_verdict": {"t_h": final["t_h"], "model_version": v2, "flagged": final["flagged"]},
        "state_dir": str(run_dir),
        "rrd": files,
        "wall_s": time.monotonic() - t0,
    }
    h = settling_text
    say(
        f"LOAD settling: before {h(study['mismatch'])} (study mismatch "
        f"{h(study['mismatch'])}), after {h(after)} (study nominal {h(study['nominal'])}); "
        f"in the stream after the second move {h(observed)}"
    )
    say(f"recording: {', '.join(files) or 'none'}; done in {report['wall_s']:.1f} s")
    return report


def _with_tails(message: str, children: list[Child | None]) -> str:
    """``message`` with the last stderr lines of every child it does not show yet."""
    for child in children:
        if child is not None and f"--- mpm {child.name} stderr" not in message:
            tail = child.stderr_tail(8)
            if tail:
                message += f"\n--- mpm {child.name} stderr ---\n{tail}"
    return message


def _undetected_report(
    opts: DemoOptions, scenario: str, outcome: Outcome, run_dir: Path, rrd: Path, t0: float
) -> dict[str, Any]:
    """The summary when no element was flagged: nothing to detect, or not excited."""
    say(f"{outcome.kind}: {outcome.reason}")
    return {
        "schema": 1,
        "scenario": scenario,
        "plant": opts.plant,
        "transport": "secure-router" if opts.secure else "router" if opts.router else "peer",
        "outcome": outcome.kind,
        "reason": outcome.reason,
        "detected": [],
        "approved": False,
        "analyses": len(outcome.verdicts),
        "verdicts": [
            {
                "window_h": [v["window"]["from_t_h"], v["window"]["to_t_h"]],
                "model_version": v["model_version"],
                "excitation_ok": v.get("excitation_ok"),
                "flagged": v["flagged"],
            }
            for v in outcome.verdicts
        ],
        "state_dir": str(run_dir),
        "rrd": sorted(str(p) for p in rrd.parent.glob(f"{rrd.stem}.*.rrd")),
        "wall_s": time.monotonic() - t0,
    }


def _refused_report(
    opts: DemoOptions,
    scenario: str,
    detected: dict[str, Any],
    proposal: dict[str, Any],
    reason: str,
    run_dir: Path,
    t0: float,
) -> dict[str, Any]:
    """The summary when an element was flagged but its proposal could not be approved
    (the gate's or the controller's checks refused it): the reason, nothing applied."""
    say(f"{APPROVAL_REFUSED}: {reason}")
    return {
        "schema": 1,
        "scenario": scenario,
        "plant": opts.plant,
        "transport": "secure-router" if opts.secure else "router" if opts.router else "peer",
        "outcome": APPROVAL_REFUSED,
        "reason": reason,
        "detected": list(detected.get("flagged", [])),
        "proposal": {"id": proposal["id"]},
        "approved": False,
        "analyses": 1,
        "state_dir": str(run_dir),
        "wall_s": time.monotonic() - t0,
    }


def settling_text(value: float | None) -> str:
    """A LOAD settling time for people: ``"0.189 h"``, or that it never settled."""
    return "not settled in 10 h" if value is None else f"{value:.3f} h"
