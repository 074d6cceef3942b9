"""Excitation plans in Rerun: the predicted and the actual CV trajectories, the plan.

Under ``<root>/plan/<plan_id>/``: ``predicted/<CV>`` (the planner's noise-free
prediction under the model in force), ``actual/<CV>`` (the measured CVs over the
plan's span), both on the ``plant_time`` timeline in whole columns, and ``summary``, a
markdown document with the steps, the predicted and reported power and the outcome.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from monitor.plans.types import Plan
from monitor.review.signals import time_columns

__all__ = ["log_plan", "plan_markdown"]

FloatArray = NDArray[np.float64]


def plan_markdown(
    plan: Plan, outcome: str | None, reported_power: Mapping[str, float] | None = None
) -> str:
    """The plan as an engineer reads it: steps, elements, powers, margins, outcome."""
    lines = [
        f"# Plan {plan.plan_id}",
        f"model v{plan.base_version}, {plan.kind}, from {plan.start_h:.2f} h "
        f"for {plan.duration_h:.2f} h; outcome: **{outcome or 'pending'}**",
        "",
        "| at (h) | variable | value |",
        "|---|---|---|",
        *(f"| {s.at_h:.2f} | {s.variable} | {s.value:.4g} |" for s in plan.steps),
        "",
        "| element | predicted bound | predicted power | reported power |",
        "|---|---|---|---|",
    ]
    for e in plan.elements:
        b = plan.predicted_bound.get(e)
        got = "" if reported_power is None else f"{reported_power.get(e, 0.0):.2f}"
        shown = "-" if b is None else f"{b:.3g}"
        lines.append(f"| {e} | {shown} | {plan.predicted_power.get(e, 0.0):.2f} | {got} |")
    lines.append("")
    lines.append("margins: " + ", ".join(f"{cv} {m:.3g}" for cv, m in plan.margins.items()))
    return "\n".join(lines)


def log_plan(
    rec: rr.RecordingStream,
    root: str,
    plan: Plan,
    actual_t_h: Sequence[float] | FloatArray,
    actual_y: FloatArray,
    outcome: str | None,
    reported_power: Mapping[str, float] | None = None,
) -> None:
    """Log ``plan``'s predicted and actual CV trajectories and its summary."""
    base = f"{root}/plan/{plan.plan_id}"
    if len(plan.predicted_t_h):
        pred = np.asarray(plan.predicted_y, float)
        cols = time_columns(np.asarray(plan.predicted_t_h, float))
        for i, cv in enumerate(plan.cv_names):
            rec.send_columns(f"{base}/predicted/{cv}", cols, rr.Scalars.columns(scalars=pred[:, i]))
    t = np.asarray(actual_t_h, float)
    if len(t):
        cols = time_columns(t)
        for i, cv in enumerate(plan.cv_names):
            rec.send_columns(
                f"{base}/actual/{cv}", cols, rr.Scalars.columns(scalars=actual_y[:, i])
            )
    rec.log(
        f"{base}/summary",
        rr.TextDocument(plan_markdown(plan, outcome, reported_power), media_type="text/markdown"),
        static=True,
    )
