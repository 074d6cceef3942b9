"""Plant and MPC in closed loop, as fast as the computer allows.

:func:`run_closed_loop` is the offline counterpart of ``mpm sim``: the same plant and
controller objects, sample by sample, recorded into a :class:`Trajectory`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from sim.model import ModelMatrix
from sim.mpc import MPC, ControllerSettings
from sim.operating_point import OperatingPoint
from sim.plant import LinearPlant

if TYPE_CHECKING:
    from sim.circuit_plant import CircuitPlant

__all__ = ["Trajectory", "run_closed_loop", "sample_times", "step_test"]

FloatArray = NDArray[np.float64]


def sample_times(duration_h: float, sample_time_h: float) -> FloatArray:
    """Plant times ``0, T, 2T, ...`` covering ``duration_h`` (h)."""
    n = round(duration_h / sample_time_h)
    times: FloatArray = np.arange(n, dtype=np.float64) * sample_time_h
    return times


@dataclass(frozen=True)
class Trajectory:
    """A closed-loop record, one row per sample (absolute values, model units).

    Attributes
    ----------
    t_h : (N,) plant time, h.
    y : (N, n_cv) measured CVs (what the controller and the monitor see).
    y_true : (N, n_cv) noise-free CVs.
    u : (N, n_mv) MVs applied over ``[t_n, t_n+1)``.
    r : (N, n_cv) set-points in force at ``t_n``.
    slack : (N, n_cv) CV-bound slack the controller planned.
    solve_s : (N,) controller compute time per step, s.
    used_solver : (N,) whether the QP solver was needed (a constraint was active).
    """

    t_h: FloatArray
    y: FloatArray
    y_true: FloatArray
    u: FloatArray
    r: FloatArray
    slack: FloatArray
    solve_s: FloatArray
    used_solver: NDArray[np.bool_]


def run_closed_loop(
    plant: LinearPlant | CircuitPlant,
    controller: MPC,
    setpoints: FloatArray,
    t_h: FloatArray,
) -> Trajectory:
    """Run ``plant`` under ``controller`` for ``len(t_h)`` samples.

    The controller computes ``u[n]`` from the measurement ``y[n]``; the plant then
    holds it for one sample. This per-sample loop is inherent: each move depends on
    the previous outputs.
    """
    N = len(t_h)
    n_cv, n_mv = controller.n_cv, controller.n_mv
    y = np.empty((N, n_cv))
    y_true = np.empty((N, n_cv))
    u = np.empty((N, n_mv))
    slack = np.empty((N, n_cv))
    solve_s = np.empty(N)
    used = np.zeros(N, dtype=bool)
    for n in range(N):
        y_true[n] = plant.true_output()
        y[n] = y_true[n] + plant.current_noise()
        step = controller.step(y[n], setpoints[n])
        u[n] = step.u
        slack[n] = step.slack
        solve_s[n] = step.solve_s
        used[n] = step.used_solver
        plant.apply(step.u)
    return Trajectory(t_h, y, y_true, u, np.asarray(setpoints, float), slack, solve_s, used)


def step_test(
    plant_model: ModelMatrix,
    controller_model: ModelMatrix,
    settings: ControllerSettings,
    operating_point: OperatingPoint,
    *,
    cv: int = 1,
    new_setpoint: float = 0.50,
    at_h: float = 1.0,
    duration_h: float = 10.0,
) -> Trajectory:
    """Noise-free, disturbance-free closed-loop set-point step (gives ``load_settling_h``)."""
    t_h = sample_times(duration_h, controller_model.sample_time_h)
    zeros = np.zeros((len(t_h), plant_model.shape[0]))
    plant = LinearPlant(plant_model, operating_point, zeros, zeros)
    r = np.tile(operating_point.y0, (len(t_h), 1))
    r[t_h >= at_h - 1e-12, cv] = new_setpoint
    return run_closed_loop(plant, MPC(controller_model, settings, operating_point), r, t_h)
