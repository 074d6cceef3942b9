"""Scenario files (SPEC section 4): what a study runs and how the plant differs.

A scenario is a TOML file; the six of the paper ship in ``sim/scenarios``. Loading
is strict: unknown keys, wrong types, unknown elements or CVs and negative durations
raise :class:`~monitor.errors.ConfigError` naming the key and the file.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from monitor.errors import ConfigError
from monitor.tomlcheck import TableReader, read_toml
from sim.model import CV_NAMES, ELEMENT_NAMES, Element, ModelMatrix, paper_model

__all__ = [
    "Disturbance",
    "Mismatch",
    "Scenario",
    "SetpointChange",
    "bundled_scenarios",
    "load_scenario",
    "parse_scenario",
]

DISTURBANCE_KINDS = ("step", "ramp", "random_walk")


@dataclass(frozen=True)
class Mismatch:
    """How one element of the plant differs from the model (factors of SPEC section 4)."""

    element: str
    gain: float = 1.0
    pole: float = 1.0
    delay: float = 1.0
    delay_add_h: float = 0.0
    time_constant: float = 1.0

    @property
    def changes_anything(self) -> bool:
        return (self.gain, self.pole, self.delay, self.delay_add_h, self.time_constant) != (
            1.0,
            1.0,
            1.0,
            0.0,
            1.0,
        )

    def apply(self, element: Element) -> Element:
        """The perturbed element: gain, then pole, then time constant, then delay."""
        k = element.k * self.gain
        a = element.a * self.pole
        k, a = k / self.time_constant, a / self.time_constant
        th = element.th * self.delay + self.delay_add_h
        return Element(k=k, a=a, th=th)


@dataclass(frozen=True)
class SetpointChange:
    """New set-points (model units) from ``at_h`` on; CVs not named keep their value."""

    at_h: float
    values: Mapping[str, float]


@dataclass(frozen=True)
class Disturbance:
    """An unmeasured output disturbance on one CV.

    ``size`` is the step size (CV units), the ramp rate (CV units per hour) or the
    random walk's standard deviation per square-root hour.
    """

    cv: str
    kind: str
    at_h: float
    size: float


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario file."""

    name: str
    description: str
    duration_h: float
    seed: int
    noise: Mapping[str, float]
    setpoints: tuple[SetpointChange, ...] = ()
    mismatches: tuple[Mismatch, ...] = ()
    disturbances: tuple[Disturbance, ...] = ()
    source: str = field(default="<memory>", compare=False)

    @property
    def mismatched_elements(self) -> list[str]:
        """Elements whose parameters actually change, in model order."""
        changed = {m.element for m in self.mismatches if m.changes_anything}
        return [name for name in ELEMENT_NAMES if name in changed]

    def plant_model(self, model: ModelMatrix) -> ModelMatrix:
        """``model`` with this scenario's mismatches applied (the simulated plant)."""
        updates: dict[str, Element] = {}
        for m in self.mismatches:
            updates[m.element] = m.apply(updates.get(m.element, model[m.element]))
        return model.with_elements(updates)

    def setpoint_schedule(
        self, y0: NDArray[np.float64], times_h: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Set-points at each time (N, n_cv), starting from the operating point ``y0``."""
        r = np.tile(np.asarray(y0, dtype=float), (len(times_h), 1))
        for change in sorted(self.setpoints, key=lambda c: c.at_h):
            active = times_h >= change.at_h - 1e-12
            for cv, value in change.values.items():
                r[active, CV_NAMES.index(cv)] = value
        return r

    def noise_std(self, scale: float = 1.0) -> NDArray[np.float64]:
        """Measurement-noise standard deviation per CV (CV units)."""
        return np.array([self.noise.get(cv, 0.0) * scale for cv in CV_NAMES])

    def disturbance_signal(
        self, times_h: NDArray[np.float64], rng: np.random.Generator, scale: float = 1.0
    ) -> NDArray[np.float64]:
        """Sum of the unmeasured output disturbances at each time, (N, n_cv), CV units.

        Random walks draw their increments from ``rng``; ``scale`` multiplies every
        disturbance (``--noise-scale``), so ``scale = 0`` gives a clean plant.
        """
        out = np.zeros((len(times_h), len(CV_NAMES)))
        for dist in self.disturbances:
            col = CV_NAMES.index(dist.cv)
            after = times_h >= dist.at_h - 1e-12
            if dist.kind == "step":
                out[after, col] += dist.size * scale
            elif dist.kind == "ramp":
                out[after, col] += dist.size * scale * (times_h[after] - dist.at_h)
            else:
                # Increment over (t_{n-1}, t_n] counted from at_h: zero at t = at_h itself.
                prev = np.concatenate([[times_h[0]], times_h[:-1]])
                elapsed = np.clip(times_h - np.maximum(prev, dist.at_h), 0.0, None)
                steps = rng.normal(size=len(times_h)) * dist.size * scale * np.sqrt(elapsed)
                out[:, col] += np.cumsum(steps)
        return out


def parse_scenario(data: Mapping[str, object], source: str) -> Scenario:
    """Build a :class:`Scenario` from parsed TOML, checking every key and type."""
    top = TableReader(data, source)
    name = top.string("name")
    description = top.string("description", "")
    duration_h = top.number("duration_h", exclusive_minimum=0.0)
    seed = top.integer("seed", minimum=0)

    noise_tab = top.table("noise")
    noise = {cv: noise_tab.number(cv, 0.0, minimum=0.0) for cv in CV_NAMES}
    noise_tab.done()

    setpoints = []
    for tab in top.array_of_tables("setpoint"):
        at_h = tab.number("at_h", minimum=0.0)
        values = {cv: tab.number(cv) for cv in CV_NAMES if tab.has(cv)}
        tab.done()
        if not values:
            raise ConfigError(f"{source}: {tab.where}: names no CV ({', '.join(CV_NAMES)})")
        setpoints.append(SetpointChange(at_h=at_h, values=values))

    mismatches = []
    for tab in top.array_of_tables("mismatch"):
        element = tab.string("element")
        if element not in ELEMENT_NAMES:
            raise tab.error("element", f"unknown element {element!r} (expected g11 ... g33)")
        m = Mismatch(
            element=element,
            gain=tab.number("gain", 1.0, exclusive_minimum=0.0),
            pole=tab.number("pole", 1.0, exclusive_minimum=0.0),
            delay=tab.number("delay", 1.0, minimum=0.0),
            delay_add_h=tab.number("delay_add_h", 0.0),
            time_constant=tab.number("time_constant", 1.0, exclusive_minimum=0.0),
        )
        tab.done()
        mismatches.append(m)

    disturbances = []
    for tab in top.array_of_tables("disturbance"):
        cv = tab.string("cv", choices=CV_NAMES)
        kind = tab.string("kind", choices=DISTURBANCE_KINDS)
        at_h = tab.number("at_h", 0.0, minimum=0.0)
        size = tab.number("size")
        if kind == "random_walk" and size < 0:
            raise tab.error("size", f"a random walk's std must be >= 0, got {size}")
        tab.done()
        disturbances.append(Disturbance(cv=cv, kind=kind, at_h=at_h, size=size))
    top.done()

    scenario = Scenario(
        name=name,
        description=description,
        duration_h=duration_h,
        seed=seed,
        noise=noise,
        setpoints=tuple(setpoints),
        mismatches=tuple(mismatches),
        disturbances=tuple(disturbances),
        source=source,
    )
    _check_delays(scenario, source)
    return scenario


def _check_delays(scenario: Scenario, source: str) -> None:
    model = paper_model()
    for n, m in enumerate(scenario.mismatches):
        th = model[m.element].th * m.delay + m.delay_add_h
        if th < 0:
            raise ConfigError(
                f"{source}: mismatch[{n}].delay_add_h: "
                f"gives a negative delay for {m.element} ({th} h)"
            )


def bundled_scenarios() -> list[str]:
    """Names of the scenarios shipped with the package."""
    folder = resources.files("sim") / "scenarios"
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a bundled scenario by name, or any scenario file by path.

    A bare name (no ``.toml`` suffix, no directory part) is a bundled scenario even if a
    file of that name happens to exist in the working directory.
    """
    text_name = str(name_or_path)
    path = Path(text_name)
    is_path = isinstance(name_or_path, Path) or path.suffix == ".toml" or len(path.parts) > 1
    bundled = resources.files("sim") / "scenarios" / f"{text_name}.toml"
    if not is_path and bundled.is_file():
        source = f"<bundled>/{text_name}.toml"
        return parse_scenario(read_toml(source, text=bundled.read_text()), source)
    if is_path or path.exists():
        if not path.is_file():
            raise ConfigError(f"{path}: no such scenario file")
        return parse_scenario(read_toml(path), str(path))
    raise ConfigError(
        f"unknown scenario {text_name!r}: not a file, and the bundled ones are "
        f"{', '.join(bundled_scenarios())}"
    )
