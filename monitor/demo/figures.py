"""LOAD settling figures of ``mpm demo``, computed the way ``mpm study`` computes them.

The study's figure of a run is the settling time of the noise-free, disturbance-free
10 h LOAD step test (0.45 -> 0.50 at 1 h) of that run's plant under that run's
controller model (:func:`sim.closed_loop.step_test`, :func:`monitor.metrics.load_settling_h`).
The demo's "before" is the scenario's plant under the controller's original model
(the study's ``mismatch`` figure, identically), its "after" the same plant under the
model the controller was redesigned with; the study's ``nominal`` figure (the
original model as plant and controller) is the reference "after" should be near.

:func:`observed_settling_h` reads a settling time off the streamed, noisy LOAD
after a set-point move instead: a variant of the study's rule on a centred moving
average (the stream has measurement noise of the same order as the 0.001 band).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from monitor.config import Config
from monitor.metrics import load_settling_h
from sim.closed_loop import step_test
from sim.model import ModelMatrix, paper_model
from sim.operating_point import PAPER_OPERATING_POINT
from sim.scenario import Scenario

__all__ = ["observed_settling_h", "settling_under", "study_settling"]

SMOOTH_H = 0.05
"""Width of the moving average :func:`observed_settling_h` applies (h)."""


def settling_under(
    scenario: Scenario, controller_model: ModelMatrix, config: Config
) -> float | None:
    """LOAD step settling (h) of ``scenario``'s plant under ``controller_model``.

    ``None``: not settled within the 10 h test.
    """
    plant = scenario.plant_model(paper_model())
    return load_settling_h(
        step_test(plant, controller_model, config.controller, PAPER_OPERATING_POINT)
    )


def study_settling(scenario: Scenario, config: Config) -> dict[str, float | None]:
    """The study's ``nominal`` and ``mismatch`` LOAD settling figures (h)."""
    model = paper_model()
    nominal = load_settling_h(step_test(model, model, config.controller, PAPER_OPERATING_POINT))
    return {"nominal": nominal, "mismatch": settling_under(scenario, model, config)}


def observed_settling_h(
    t_h: NDArray[np.float64],
    load: NDArray[np.float64],
    move_t_h: float,
    target: float,
    *,
    band: float = 0.001,
    sample_time_h: float,
) -> float | None:
    """Settling time (h) of streamed LOAD after a move at ``move_t_h`` to ``target``.

    Parameters
    ----------
    t_h, load : plant times (h) and measured LOAD (fraction) from the move on, sorted.
    band : half-width of the settled band (fraction), as in the study.
    sample_time_h : sample time (h), sets the moving average's length.

    Returns
    -------
    The time from the move to the first sample after which the moving average of
    LOAD stays within ``band`` of ``target`` (h); ``None`` if it ends outside the
    band or the record holds less than one averaging width.
    """
    width = max(1, round(SMOOTH_H / sample_time_h))
    keep = t_h >= move_t_h - 1e-9
    t, y = t_h[keep], load[keep]
    if len(y) < 2 * width:
        return None
    smooth = np.convolve(y, np.ones(width) / width, mode="valid")
    t_mid = t[width // 2 : width // 2 + len(smooth)]
    outside = np.abs(smooth - target) > band
    if outside[-1]:
        return None
    idx = np.nonzero(outside)[0]
    first_inside = 0 if len(idx) == 0 else int(idx[-1]) + 1
    return float(max(t_mid[first_inside] - move_t_h, 0.0))
