"""Built-in planner ``closed_loop_steps``: set-point steps sized in closed loop.

Beyond the paper (which judges one window of routine data). For the elements a window
left inconclusive, the planner tries one set-point step-and-return per CV, in the
direction with more room to the CV's limits, and simulates it with the controller's
own MPC on the model in force (plant = model: the null the detector tests), starting
from the window's set-point history so the loop is where the plant is. Two things are
read off each simulation:

* the CVs' excursion per unit of step, which caps the step so the noise-free predicted
  CVs keep ``margin_fraction`` of each CV's range from its limits;
* the bound the detector itself reports (``request.bound_of``) on the window ending at
  the plan's end, with white noise of the level measured in the window, which gives
  the power (:func:`~monitor.plans.types.power_from_bound`).

In a linear loop the information grows with the square of the step, so the detector's
bound falls as ``1 / amplitude``: the step that reaches ``target_power`` is the trial
step times ``bound / required bound``, capped by the margins and ``max_step_fraction``.
The CV whose step brings the most elements to the target power is kept (then the one
whose weakest element has the most power, then the smallest step for its room),
re-simulated at that size, and its prediction is what the plan states.

Options (``[analysis.planners.closed_loop_steps]``) and defaults: ``target_power =
0.9``, ``duration_h = 5.0`` (one detector window), ``return_fraction = 0.5`` (the
set-point goes back half-way through), ``margin_fraction = 0.1``, ``max_step_fraction =
0.25`` (no step larger than a quarter of the CV's range), ``noise_draws = 3``
(predicted bound: median over draws), ``trial_draws = 1`` (the same, for the trial
steps), ``seed = 0``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from monitor import hookimpl
from monitor.plans.types import (
    Plan,
    PlannerSpec,
    PlanRequest,
    PlanStep,
    bound_for_power,
    power_from_bound,
)
from monitor.plugin_options import read_options
from monitor.window import Window
from plugins.excitation import numeric_checks
from sim.closed_loop import Trajectory, run_closed_loop
from sim.model import ModelMatrix
from sim.mpc import MPC, ControllerSettings
from sim.operating_point import OperatingPoint
from sim.plant import LinearPlant

__all__ = ["ClosedLoopStepPlanner", "noise_level"]

FloatArray = NDArray[np.float64]

DEFAULTS: dict[str, float] = {
    "target_power": 0.9,
    "duration_h": 5.0,
    "return_fraction": 0.5,
    "margin_fraction": 0.1,
    "max_step_fraction": 0.25,
    "noise_draws": 3,
    "trial_draws": 1,
    "seed": 0,
}


def noise_level(window: Window) -> FloatArray:
    """White-noise level of each CV's residual (CV units): the median absolute first
    difference over ``0.6745 * sqrt(2)``, robust to steps and slow drifts."""
    d = np.diff(window.residuals, axis=0)
    mad = np.median(np.abs(d - np.median(d, axis=0)), axis=0)
    level: FloatArray = mad / (0.6745 * np.sqrt(2.0))
    return level


@dataclass(frozen=True)
class _Trial:
    cv: int
    sign: float
    amplitude: float
    room: float
    max_amplitude: float
    bounds: dict[str, float | None]


class ClosedLoopStepPlanner:
    """Set-point step-and-return tests sized with the MPC on the model in force."""

    name = "closed_loop_steps"

    def __init__(self, options: Mapping[str, Any] | None = None) -> None:
        self.options: dict[str, float] = read_options(
            self.name, options or {}, numeric_checks(DEFAULTS)
        )

    # -- simulation ---------------------------------------------------------------
    def _schedule(self, req: PlanRequest, cv: int, step: float) -> tuple[FloatArray, int, int]:
        """Set-points: the window's history, then the plan (``step`` on ``cv``)."""
        o = self.options
        T = req.model.sample_time_h
        n_plan = round(o["duration_h"] / T)
        n_up = round(o["return_fraction"] * n_plan)
        prefix = req.window.r
        plan = np.tile(prefix[-1], (n_plan, 1))
        plan[:n_up, cv] += step
        return np.vstack([prefix, plan]), len(prefix), n_plan

    def _simulate(
        self,
        model: ModelMatrix,
        settings: ControllerSettings,
        op: OperatingPoint,
        r: FloatArray,
        noise: FloatArray,
    ) -> Trajectory:
        t_h = np.arange(len(r), dtype=float) * model.sample_time_h
        plant = LinearPlant(model, op, noise, np.zeros_like(noise))
        return run_closed_loop(plant, MPC(model, settings, op), r, t_h)

    def _predicted_bounds(
        self,
        req: PlanRequest,
        r: FloatArray,
        n_prefix: int,
        rng: np.random.Generator,
        n_draws: int,
    ) -> dict[str, float | None]:
        """Median over ``n_draws`` noise draws of the detector's bound on the plan's window."""
        sigma = noise_level(req.window)
        draws: dict[str, list[float]] = {e: [] for e in req.inconclusive}
        for _ in range(n_draws):
            noise = rng.normal(size=r.shape) * sigma
            traj = self._simulate(req.model, req.controller, req.limits, r, noise)
            window = Window.from_trajectory(traj, req.model, req.limits).slice(n_prefix)
            got = req.bound_of(window)
            for e in req.inconclusive:
                b = got.get(e)
                draws[e].append(np.inf if b is None else float(b))
        return {
            e: (float(np.median(v)) if np.isfinite(np.median(v)) else None)
            for e, v in draws.items()
        }

    # -- planning -----------------------------------------------------------------
    def _trial(
        self, req: PlanRequest, cv: int, base: FloatArray, rng: np.random.Generator
    ) -> _Trial | None:
        op = req.limits
        margin = self.options["margin_fraction"] * (op.y_max - op.y_min)
        now = req.window.r[-1, cv]
        up, down = op.y_max[cv] - margin[cv] - now, now - op.y_min[cv] - margin[cv]
        sign, room = (1.0, up) if up >= down else (-1.0, down)
        if room <= 0:
            return None
        cap = self.options["max_step_fraction"] * float(op.y_max[cv] - op.y_min[cv])
        a0 = min(0.5 * room, cap)
        r, n_prefix, _ = self._schedule(req, cv, sign * a0)
        zero = np.zeros_like(r)
        y = self._simulate(req.model, req.controller, op, r, zero).y_true[n_prefix:]
        per_unit = (y - base) / a0
        max_amplitude = min(
            _largest_step(base, per_unit, op.y_min + margin, op.y_max - margin), cap
        )
        bounds = self._predicted_bounds(req, r, n_prefix, rng, int(self.options["trial_draws"]))
        return _Trial(cv, sign, a0, room, max_amplitude, bounds)

    def plan(self, request: PlanRequest) -> Plan | None:
        """A step test on one CV for ``request.inconclusive``, or ``None`` when no CV has
        room to move inside its margins."""
        o = self.options
        req = request
        if not req.inconclusive:
            return None
        rng = np.random.default_rng(int(o["seed"]))
        op = req.limits
        r0, n_prefix, n_plan = self._schedule(req, 0, 0.0)
        base = self._simulate(req.model, req.controller, op, r0, np.zeros_like(r0)).y_true
        base = base[n_prefix:]
        needed = bound_for_power(o["target_power"], req.threshold)
        best: tuple[tuple[float, float, float], float, _Trial] | None = None
        for cv in range(req.model.shape[0]):
            trial = self._trial(req, cv, base, rng)
            if trial is None:
                continue
            worst = max(np.inf if b is None else b for b in trial.bounds.values())
            amplitude = min(trial.amplitude * worst / needed, trial.max_amplitude)
            if not np.isfinite(amplitude) or amplitude <= 0:
                continue
            powers = [
                power_from_bound(
                    None if b is None else b * trial.amplitude / amplitude, req.threshold
                )
                for b in trial.bounds.values()
            ]
            # most elements at the target power, then the weakest one's power, then
            # the smallest step for the room the CV has
            reached = sum(p >= o["target_power"] - 1e-9 for p in powers)
            key = (-float(reached), -min(powers), amplitude / trial.room)
            if best is None or key < best[0]:
                best = (key, amplitude, trial)
        if best is None:
            return None
        _, amplitude, trial = best
        step = trial.sign * amplitude
        r, n_prefix, n_plan = self._schedule(req, trial.cv, step)
        bounds = self._predicted_bounds(req, r, n_prefix, rng, int(o["noise_draws"]))
        y = self._simulate(req.model, req.controller, op, r, np.zeros_like(r)).y_true[n_prefix:]
        T = req.model.sample_time_h
        cv_name = req.model.cv_names[trial.cv]
        now = float(req.window.r[-1, trial.cv])
        margins = o["margin_fraction"] * (op.y_max - op.y_min)
        stride = max(1, n_plan // 360)  # the stored trajectory: at most 360 points
        return Plan(
            plan_id=(
                f"{req.plant}-v{req.model.version}-plan-{''.join(req.inconclusive)}"
                f"-{round(req.start_h / T)}"
            ),
            plant=req.plant,
            base_version=req.model.version,
            kind="setpoint_steps",
            start_h=req.start_h,
            duration_h=n_plan * T,
            steps=(
                PlanStep(0.0, cv_name, now + step),
                PlanStep(round(o["return_fraction"] * n_plan) * T, cv_name, now),
            ),
            elements=tuple(req.inconclusive),
            target_power=o["target_power"],
            threshold=req.threshold,
            predicted_bound=bounds,
            predicted_power={e: power_from_bound(b, req.threshold) for e, b in bounds.items()},
            margins={c: float(m) for c, m in zip(req.model.cv_names, margins, strict=True)},
            cv_names=tuple(req.model.cv_names),
            predicted_t_h=tuple(req.start_h + np.arange(0, n_plan, stride) * T),
            predicted_y=tuple(tuple(row) for row in y[::stride]),
            planner=self.name,
        )


def _largest_step(
    base: FloatArray, per_unit: FloatArray, low: FloatArray, high: FloatArray
) -> float:
    """The largest ``A >= 0`` with ``low <= base + A * per_unit <= high`` throughout."""
    with np.errstate(divide="ignore", invalid="ignore"):
        up = np.where(per_unit > 0, (high - base) / per_unit, np.inf)
        down = np.where(per_unit < 0, (low - base) / per_unit, np.inf)
    return float(max(0.0, min(up.min(), down.min())))


@hookimpl
def mpm_register_planners(register: Any) -> None:
    register(
        PlannerSpec(
            "closed_loop_steps",
            ClosedLoopStepPlanner,
            "set-point step-and-return sized with the MPC on the model in force",
        )
    )
