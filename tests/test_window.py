"""The analysis window: residuals with correct initial conditions."""

from __future__ import annotations

import numpy as np
import pytest

from monitor.config import Config
from monitor.study import run_streams, simulate_run
from monitor.window import Window
from sim.lti import ElementState
from sim.model import paper_model
from sim.operating_point import PAPER_OPERATING_POINT as OP
from sim.scenario import load_scenario


def _window(config: Config, name: str, noise_scale: float = 1.0) -> Window:
    model = paper_model()
    scenario = load_scenario(name)
    traj = simulate_run(
        scenario,
        scenario.plant_model(model),
        model,
        config,
        run_streams(7)[1],
        noise_scale=noise_scale,
    )
    return Window.from_trajectory(traj, model, OP)


def test_residual_is_zero_when_plant_equals_model_and_noise_is_off(config: Config) -> None:
    window = _window(config, "nominal", noise_scale=0.0)
    assert np.abs(window.residuals).max() < 1e-12


def test_window_starting_mid_transient_keeps_the_residual(config: Config) -> None:
    """A window that starts 20 min after the LOAD step gets the model state there."""
    full = _window(config, "gain-g21")
    start = round((1.0 + 1 / 3) / full.sample_time_h)
    part = full.slice(start)
    assert np.abs(part.u[0] - part.u0).max() > 1.0  # really mid-transient
    np.testing.assert_allclose(part.residuals, full.residuals[start:], rtol=0, atol=1e-12)
    # Starting the same samples from rest instead gives a visibly wrong residual.
    naive = Window(
        part.t_h,
        part.u,
        part.y,
        part.r,
        part.model,
        ElementState.zeros(part.model),
        part.u0,
        part.y0,
    )
    assert np.abs(naive.residuals - part.residuals).max() > 10 * np.std(full.residuals[:300])


def test_window_rejects_misaligned_arrays(config: Config) -> None:
    full = _window(config, "nominal")
    with pytest.raises(ValueError, match="window u"):
        Window(
            full.t_h,
            full.u[:-1],
            full.y,
            full.r,
            full.model,
            full.initial_state,
            full.u0,
            full.y0,
        )
