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

In a linear loop the information grows with the square of the step and adds over
steps, so each element's bound falls as ``1 / amplitude`` and the powers of any plan of
these steps follow from the trials. The planner picks one CV's step (or, with
``max_cvs = 2``, two CVs' steps one after the other, each over half the plan) with the
most elements at
``target_power``, then the weakest element's power highest, then the smallest steps
for their room (each capped by the margins and ``max_step_fraction``, then shrunk
together while every element still reaches the target); it re-simulates that plan, and
that prediction is what the plan states.

Options and their defaults: :class:`PlannerOptions`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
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
    power_from_bound,
)
from monitor.plugin_options import PluginOptions, given_or_default, number, option
from monitor.window import Window
from sim.closed_loop import Trajectory, run_closed_loop
from sim.model import ModelMatrix
from sim.mpc import MPC, ControllerSettings
from sim.operating_point import OperatingPoint
from sim.plant import LinearPlant

__all__ = ["ClosedLoopStepPlanner", "PlannerOptions", "noise_level"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PlannerOptions(PluginOptions):
    """Options of ``closed_loop_steps``.

    Attributes
    ----------
    target_power : float
        Power each inconclusive element should reach at the plan's end, in (0, 1).
    duration_h : float
        Length of the plan, h (default one detector window).
    return_fraction : float
        Fraction of the plan after which the set-point goes back, in (0, 1].
    margin_fraction : float
        Least distance of the noise-free predicted CVs from their limits, as a fraction
        of each CV's range.
    max_step_fraction : float
        Largest step, as a fraction of the CV's range.
    max_cvs : int
        1: one CV's step; 2: also try two CVs' steps one after the other.
    noise_draws : int
        Noise draws whose median bound is the plan's predicted bound.
    trial_draws : int
        The same, for each trial step.
    seed : int
        Seed of the planner's noise draws.
    """

    plugin = "closed_loop_steps"
    target_power: float = option(0.9, number(0.0, 1.0, open_lo=True, open_hi=True))
    duration_h: float = option(5.0, number(0.0, open_lo=True))
    return_fraction: float = option(0.5, number(0.0, 1.0, open_lo=True))
    margin_fraction: float = option(0.1, number(0.0, 0.5, open_hi=True))
    max_step_fraction: float = option(0.25, number(0.0, 1.0, open_lo=True))
    max_cvs: int = option(1, number(1, 2, integer=True))
    noise_draws: int = option(3, number(1, integer=True))
    trial_draws: int = option(1, number(1, integer=True))
    seed: int = option(0, number(0, integer=True))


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

    def __init__(self, options: PlannerOptions | None = None) -> None:
        self.options = given_or_default(PlannerOptions, options)

    @classmethod
    def from_config(cls, table: Mapping[str, Any]) -> ClosedLoopStepPlanner:
        """The planner with the options of its configuration table."""
        return cls(PlannerOptions.parse(table))

    # -- simulation ---------------------------------------------------------------
    def _schedule(
        self, req: PlanRequest, moves: Sequence[tuple[int, float, float, float]]
    ) -> tuple[FloatArray, int, int]:
        """Set-points: the window's history, then the plan; each move ``(cv, step, from,
        to)`` adds ``step`` to ``cv``'s set-point from ``from`` to ``to`` (fractions of
        the plan's duration)."""
        T = req.model.sample_time_h
        n_plan = round(self.options["duration_h"] / T)
        prefix = req.window.r
        plan = np.tile(prefix[-1], (n_plan, 1))
        for cv, step, start, stop in moves:
            plan[round(start * n_plan) : round(stop * n_plan), cv] += step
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
        r, n_prefix, _ = self._schedule(
            req, [(cv, sign * a0, 0.0, self.options["return_fraction"])]
        )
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
        r0, n_prefix, n_plan = self._schedule(req, [])
        base = self._simulate(req.model, req.controller, op, r0, np.zeros_like(r0)).y_true
        base = base[n_prefix:]
        trials = [t for cv in range(req.model.shape[0]) if (t := self._trial(req, cv, base, rng))]
        choice = _choose(trials, req.threshold, o["target_power"], int(o["max_cvs"]))
        if choice is None:
            return None
        half = o["return_fraction"]
        if len(choice) == 1:
            ((trial, amplitude),) = choice
            moves = [(trial.cv, trial.sign * amplitude, 0.0, half)]
        else:  # one after the other, each over half the plan
            moves = [
                (t.cv, t.sign * a, i * 0.5, i * 0.5 + 0.5 * half) for i, (t, a) in enumerate(choice)
            ]
        r, n_prefix, n_plan = self._schedule(req, moves)
        bounds = self._predicted_bounds(req, r, n_prefix, rng, int(o["noise_draws"]))
        y = self._simulate(req.model, req.controller, op, r, np.zeros_like(r)).y_true[n_prefix:]
        T = req.model.sample_time_h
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
            steps=tuple(
                PlanStep(
                    round(at * n_plan) * T,
                    req.model.cv_names[cv],
                    float(req.window.r[-1, cv]) + (step if at == start else 0.0),
                )
                for cv, step, start, stop in moves
                for at in (start, stop)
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


def _powers(parts: Sequence[tuple[_Trial, float]], threshold: float, share: float) -> list[float]:
    """Predicted powers of steps ``(trial, amplitude)`` each over ``share`` of the plan:
    information adds, and grows with the amplitude squared."""
    elements = parts[0][0].bounds
    out = []
    for e in elements:
        info = sum(
            share * (a / t.amplitude) ** 2 / b**2
            for t, a in parts
            if (b := t.bounds.get(e)) is not None and b > 0
        )
        out.append(power_from_bound(1.0 / np.sqrt(info) if info > 0 else None, threshold))
    return out


def _choose(
    trials: Sequence[_Trial], threshold: float, target: float, max_cvs: int
) -> list[tuple[_Trial, float]] | None:
    """The steps (one CV, or two one after the other) and their amplitudes: the most
    elements at ``target`` power, then the weakest element's power highest, then the
    smallest steps for their CVs' room; each amplitude at most its trial's maximum,
    shrunk together while every element still reaches the target."""
    best: tuple[tuple[float, float, float], list[tuple[_Trial, float]]] | None = None
    groups = [[t] for t in trials]
    if max_cvs >= 2:
        groups += [[a, b] for i, a in enumerate(trials) for b in trials[i + 1 :]]
    for group in groups:
        share = 1.0 if len(group) == 1 else 0.5
        full = [(t, t.max_amplitude) for t in group if t.max_amplitude > 0]
        if len(full) != len(group):
            continue
        powers = _powers(full, threshold, share)
        if min(powers) >= target:  # shrink all steps by one factor to just reach it
            lo, hi = 0.0, 1.0
            for _ in range(30):  # bisection: the powers grow with the factor
                mid = 0.5 * (lo + hi)
                if min(_powers([(t, a * mid) for t, a in full], threshold, share)) >= target:
                    hi = mid
                else:
                    lo = mid
            full = [(t, a * hi) for t, a in full]
            powers = _powers(full, threshold, share)
        reached = sum(p >= target - 1e-9 for p in powers)
        key = (-float(reached), -min(powers), sum(a / t.room for t, a in full))
        if best is None or key < best[0]:
            best = (key, full)
    return None if best is None else best[1]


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
            ClosedLoopStepPlanner.from_config,
            "set-point step-and-return sized with the MPC on the model in force",
        )
    )
