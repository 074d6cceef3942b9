"""Which plant a scenario runs on: the ``[plant]`` table of a scenario file.

``kind = "linear"`` (the default) is the perturbed copy of the controller's model;
``kind = "circuit"`` is the nonlinear milling circuit of :mod:`sim.circuit` with
its parameters changed over time by ``[[plant.change]]`` entries (a step to
``factor`` x nominal, or a drift of ``rate_per_h``). On the circuit the controller's
model is the one identified by step tests on the unchanged circuit, or the file named
by ``[controller] model`` (or ``[plant] model``: a path relative to the scenario file,
TOML or JSON, as written by ``mpm identify --json``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from monitor.errors import ConfigError
from monitor.tomlcheck import TableReader
from sim import model_file
from sim.circuit import PAPER_POINT_DERIVED, PARAMETER_NAMES, CircuitParameters
from sim.circuit_plant import CircuitPlant, ParameterChange
from sim.closed_loop import Trajectory, run_closed_loop, sample_times
from sim.model import ModelMatrix
from sim.mpc import MPC, ControllerSettings
from sim.operating_point import OperatingPoint
from sim.plant import LinearPlant

__all__ = [
    "PLANT_KINDS",
    "PlantSpec",
    "build_plant",
    "circuit_step_test",
    "controller_model",
    "parse_plant",
    "read_model_file",
    "truth_model",
]

PLANT_KINDS = ("linear", "circuit")
FloatArray = NDArray[np.float64]
MAX_RATE_PER_H = 1.0
FACTOR_RANGE = (0.2, 5.0)


@dataclass(frozen=True)
class PlantSpec:
    """The ``[plant]`` table: its kind, the circuit's changes and the model file."""

    kind: str = "linear"
    changes: tuple[ParameterChange, ...] = ()
    model_file: str = ""

    @property
    def is_circuit(self) -> bool:
        return self.kind == "circuit"

    def circuit(self) -> CircuitParameters:
        """The circuit's nominal parameters."""
        return PAPER_POINT_DERIVED


def parse_plant(top: TableReader, duration_h: float, source: str) -> PlantSpec:
    """Read ``[plant]`` from the scenario's top table (absent: the linear plant)."""
    controller_file, controller_key = "", "controller.model"
    if top.has("controller"):
        ctab = top.table("controller")
        controller_file = ctab.string("model", "")
        ctab.done()
    if not top.has("plant"):
        if controller_file:
            raise ConfigError(f'{source}: {controller_key}: needs plant.kind = "circuit"')
        return PlantSpec()
    tab = top.table("plant")
    kind = tab.string("kind", "linear", choices=PLANT_KINDS)
    model_file = tab.string("model", "")
    if model_file and controller_file:
        raise tab.error("model", f"give the controller's model once, as {controller_key}")
    key = controller_key if controller_file else "plant.model"
    model_file = model_file or controller_file
    changes = []
    for entry in tab.array_of_tables("change"):
        at_h = entry.number("at_h", 0.0, minimum=0.0)
        if at_h >= duration_h:
            raise entry.error(
                "at_h", f"{at_h:g} h is not within the run (expected 0 <= at_h < {duration_h:g})"
            )
        parameter = entry.string("parameter", choices=PARAMETER_NAMES)
        if entry.has("factor") and entry.has("rate_per_h"):
            raise entry.error("rate_per_h", "give either factor (a step) or rate_per_h (a drift)")
        if not (entry.has("factor") or entry.has("rate_per_h")):
            raise entry.missing("factor")
        factor = entry.number("factor", 1.0, minimum=FACTOR_RANGE[0], maximum=FACTOR_RANGE[1])
        rate = entry.number("rate_per_h", 0.0, minimum=-MAX_RATE_PER_H, maximum=MAX_RATE_PER_H)
        entry.done()
        changes.append(ParameterChange(at_h, parameter, factor, rate))
    tab.done()
    if changes and kind != "circuit":
        raise ConfigError(f'{source}: plant.change: needs plant.kind = "circuit"')
    if kind == "circuit" and top.has("mismatch"):
        raise ConfigError(
            f'{source}: mismatch: element mismatches need plant.kind = "linear"; '
            "on the circuit, change its parameters with [[plant.change]]"
        )
    if model_file and kind != "circuit":
        raise ConfigError(f'{source}: {key}: needs plant.kind = "circuit"')
    if model_file and not source.startswith("<"):
        model_file = str((Path(source).parent / model_file).resolve())
    if model_file:
        read_model_file(model_file, f"{source}: {key}")
    return PlantSpec(kind=kind, changes=tuple(changes), model_file=model_file)


def read_model_file(path: str, where: str) -> ModelMatrix:
    """The controller's model from a model file (the documented format of
    :mod:`sim.model_file`, which also reads what ``mpm identify --json`` writes)."""
    try:
        return model_file.read_model_file(path).model
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from exc


@lru_cache(maxsize=16)
def _identified(params: CircuitParameters) -> ModelMatrix:
    from sim.identify import identify

    return identify(params).model


def controller_model(spec: PlantSpec, default: ModelMatrix) -> ModelMatrix:
    """The controller's model for a scenario: ``default`` on the linear plant; on the
    circuit the ``model`` file, or the noise-free identification of the circuit."""
    if not spec.is_circuit:
        return default
    if spec.model_file:
        return read_model_file(spec.model_file, "plant.model")
    return _identified(spec.circuit())


def build_plant(
    spec: PlantSpec,
    plant_model: ModelMatrix,
    op: OperatingPoint,
    noise: FloatArray,
    disturbance: FloatArray,
    *,
    changed: bool = True,
    later: Sequence[tuple[int, ModelMatrix]] = (),
) -> LinearPlant | CircuitPlant:
    """The plant of a run: ``plant_model`` on the linear plant (becoming each of
    ``later``'s models from its sample on); on the circuit, the circuit with the
    scenario's changes (``changed``) or without them."""
    if not spec.is_circuit:
        return LinearPlant(plant_model, op, noise, disturbance, later)
    changes = spec.changes if changed else ()
    return CircuitPlant(spec.circuit(), op, noise, disturbance, changes, plant_model.sample_time_h)


def truth_model(spec: PlantSpec, at_h: float) -> ModelMatrix:
    """The circuit's local linear model with the changes in force at ``at_h``,
    identified noise-free by the same step tests at its new operating point."""
    from sim.circuit_plant import parameters_at

    return _identified(parameters_at(spec.circuit(), spec.changes, at_h))


def circuit_step_test(
    spec: PlantSpec,
    controller_model: ModelMatrix,
    settings: ControllerSettings,
    op: OperatingPoint,
    *,
    changes_at_h: float | None,
    duration_h: float = 10.0,
) -> Trajectory:
    """The study's noise-free closed-loop LOAD step (45% to 50% at 1 h) on the circuit.

    The circuit starts at rest with the changes in force at ``changes_at_h`` (none if
    ``None``) and the controller works around that rest point's MVs, so the test
    measures the response to the set-point step, not the move to a new operating point.
    """
    from sim.circuit_plant import parameters_at, rest_point

    params = spec.circuit()
    if changes_at_h is not None:
        params = parameters_at(params, spec.changes, changes_at_h)
    rest = rest_point(params, op)
    local = replace(op, u0=rest.u)
    t_h = sample_times(duration_h, controller_model.sample_time_h)
    zeros = np.zeros((len(t_h), 3))
    plant = CircuitPlant(params, local, zeros, zeros, (), controller_model.sample_time_h)
    r = np.tile(op.y0, (len(t_h), 1))
    r[t_h >= 1.0 - 1e-12, 1] = 0.50
    return run_closed_loop(plant, MPC(controller_model, settings, local), r, t_h)
