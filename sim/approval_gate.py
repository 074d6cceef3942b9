"""The controller's gate: which approved models it applies, and the plausibility bound.

:class:`ControllerGate` admits an approval bundle only when it is signed by a key the
controller trusts as an approver, over a proposal signed by a key it trusts as a
monitor (:func:`~monitor.wire.approvals.open_bundle`), for this plant and the model in
force, with a proposal id this run never applied and made against this run's model
(a replay, within the run or from another one, is refused), passing the
structural checks of :func:`~sim.live.check_approved` and, unless the approval says the
change was confirmed as large, :func:`implausible_change`. The engineer's gate calls the
same functions before it records a decision.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from monitor.wire.approvals import ApprovalRejected, bundle_proposal_id, open_bundle
from monitor.wire.payload import ApprovedModel, ElementParams
from monitor.wire.signing import Trust
from sim.live import LiveLoop
from sim.model import ModelMatrix

__all__ = ["POLE_FLOOR_PER_H", "Admission", "ControllerGate", "implausible_change"]

POLE_FLOOR_PER_H = 0.01
"""Poles are compared above this floor, 1/h (a 100 h time constant)."""


def implausible_change(
    elements: dict[str, ElementParams],
    current: ModelMatrix,
    factor: float,
) -> str | None:
    """Why ``elements`` move too far from ``current``, or ``None``.

    An element's gain magnitude, pole or delay may change by at most ``factor`` up or
    down. Delays compare as ``th + T`` (``T`` the sample time, h), so a zero delay may
    grow to ``(factor - 1) T``; poles as ``a + POLE_FLOOR_PER_H``, so the near-integrators
    (``a = 1e-6`` 1/h) may take any pole below ``(factor - 1) * 0.01`` 1/h, a time
    constant no window of a few hours tells from an integrator. The reason starts with
    ``implausible``.
    """
    T = current.sample_time_h
    floor = POLE_FLOOR_PER_H
    for name, old in current.items():
        new = elements[name]
        for what, a, b in (
            ("gain", abs(old.k), abs(new.k)),
            ("pole", old.a + floor, new.a + floor),
            ("delay", old.th + T, new.th + T),
        ):
            if a > 0 and b > 0 and max(a / b, b / a) <= factor:
                continue
            ratio = max(a / b, b / a) if a > 0 and b > 0 else float("inf")
            return (
                f"implausible: {name} {what} moves by x{ratio:.3g} (more than the "
                f"max_change_factor {factor:g}); approve it with --large if it was confirmed"
            )
    return None


@dataclass(frozen=True)
class Admission:
    """The gate's answer: the model to apply, or ``None`` and why."""

    approved: ApprovedModel | None
    proposal_id: str | None
    reason: str | None
    large: bool = False


class ControllerGate:
    """Decides, for one controller run, which approval bundles are applied.

    Parameters
    ----------
    trust : the monitor and approver keys the controller trusts.
    max_change_factor : the plausibility bound (``[controller] max_change_factor``).
    applied : proposal ids this run applied before (from its state file).
    clock : wall-clock seconds, for approval expiry.
    """

    def __init__(
        self,
        trust: Trust,
        *,
        max_change_factor: float,
        applied: Iterable[str] = (),
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.trust = trust
        self.max_change_factor = max_change_factor
        self.applied: set[str] = set(applied)
        self.clock = clock

    def admit(self, raw: bytes, loop: LiveLoop) -> Admission:
        """Whether ``loop`` may apply the bundle ``raw`` now (nothing is changed)."""
        try:
            verified = open_bundle(raw, self.trust, self.clock())
        except ApprovalRejected as err:
            return Admission(None, bundle_proposal_id(raw), str(err))
        approved = verified.approved
        pid = approved.proposal_id
        if pid in self.applied:
            return Admission(None, pid, f"replay: proposal {pid} was applied already")
        run = verified.controller_run
        if run is not None and run != loop.run_id:
            return Admission(
                None, pid, f"replay: proposal made against controller run {run}, not this run"
            )
        reason = loop.check(approved)
        if reason is None and not verified.large:
            reason = implausible_change(approved.elements, loop.model, self.max_change_factor)
        if reason is not None:
            return Admission(None, pid, reason, verified.large)
        return Admission(approved, pid, None, verified.large)

    def applied_now(self, proposal_id: str) -> None:
        """Record that ``proposal_id`` was applied (never again in this run)."""
        self.applied.add(proposal_id)
