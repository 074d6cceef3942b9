"""How a demo run ends before any approval: detected, nothing to detect, or not excited.

The simulator holds at a plant time after the scenario's last set-point move, so
from then on no new data comes. The monitor has said all it will about the data it
has once its health shows every held sample sealed, no analysis in flight, and as
many verdict lines out as analyses run. Then, if no verdict flagged an element, the
answer is "nothing to detect" (an analysis ran and flagged nothing) or "not excited"
(no analysis ran; the excitation check's last reason says why). Waiting on these
events, not on a fixed time, bounds the demo on every scenario without guessing.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh

from monitor.demo.children import Child, ChildError

__all__ = [
    "APPROVAL_REFUSED",
    "DETECTED",
    "NOTHING_DETECTED",
    "NOT_EXCITED",
    "Outcome",
    "wait_for_outcome",
]

DETECTED, NOTHING_DETECTED, NOT_EXCITED = "detected", "nothing-detected", "not-excited"
APPROVAL_REFUSED = "approval-refused"
"""Detected, but the gate or the controller refused the proposal (the reason says which)."""
POLL_S = 0.2


@dataclass
class Outcome:
    """``kind`` one of the three; ``verdict`` the flagging verdict (``detected``);
    ``reason`` why nothing was flagged; ``verdicts`` every verdict line so far."""

    kind: str
    verdict: dict[str, Any] | None = None
    reason: str = ""
    verdicts: list[dict[str, Any]] = field(default_factory=list)


def _health(session: zenoh.Session, key: str) -> dict[str, Any] | None:
    for reply in session.get(key, timeout=2.0):
        if reply.ok is not None:
            found: dict[str, Any] = json.loads(reply.ok.payload.to_bytes())
            return found
    return None


def _said_all(h: dict[str, Any] | None, hold_seq: int, verdict_lines: int) -> bool:
    return (
        h is not None
        and h.get("sealed_seq") is not None
        and h["sealed_seq"] >= hold_seq - 1
        and h.get("analyses_running") == 0
        and verdict_lines >= h["analyses_run"]
    )


def wait_for_outcome(
    sim: Child, mon: Child, session: zenoh.Session, health_key: str, timeout: float
) -> Outcome:
    """The first flagging verdict, or what the monitor concluded once the sim holds.

    Raises
    ------
    ChildError
        If neither happens within ``timeout`` s (naming what was awaited and the
        children's state), or a child exits.
    """
    deadline = time.monotonic() + timeout
    while True:
        verdicts = mon.matching(lambda i: i.get("event") == "verdict")
        flagged = [v for v in verdicts if v["flagged"]]
        if flagged:
            return Outcome(DETECTED, verdict=flagged[0], verdicts=verdicts)
        holding = sim.matching(lambda i: i.get("event") == "holding")
        if holding:
            h = _health(session, health_key)
            if _said_all(h, int(holding[0]["seq"]), len(verdicts)):
                # the lines of the same main-loop pass as the health answer
                verdicts = mon.matching(lambda i: i.get("event") == "verdict")
                if any(v["flagged"] for v in verdicts):
                    continue
                assert h is not None
                return _no_detection(verdicts, h)
        for child in (sim, mon):
            if child.proc.poll() is not None:
                raise ChildError(
                    f"mpm {child.name}: exited with code {child.proc.returncode} before the "
                    f"monitor's answer\n--- mpm {child.name} stderr ---\n{child.stderr_tail()}"
                )
        if time.monotonic() > deadline:
            what = "the sim to hold" if not holding else "the monitor to finish its analyses"
            raise ChildError(f"mpm demo: no answer within {timeout:g} s (waiting for {what})")
        time.sleep(POLL_S)


def _no_detection(verdicts: list[dict[str, Any]], health: dict[str, Any]) -> Outcome:
    excited = [v for v in verdicts if v.get("excitation_ok")]
    if excited:
        last = excited[-1]["window"]
        return Outcome(
            NOTHING_DETECTED,
            reason=(
                f"{len(excited)} analysis(es) of excited windows flagged nothing "
                f"(last {last['from_t_h']:.2f}-{last['to_t_h']:.2f} h)"
            ),
            verdicts=verdicts,
        )
    if verdicts:
        return Outcome(
            NOT_EXCITED, reason="the excitation check failed in every window", verdicts=verdicts
        )
    reason = health.get("last_skip") or "no window was analysed"
    return Outcome(NOT_EXCITED, reason=str(reason), verdicts=verdicts)
