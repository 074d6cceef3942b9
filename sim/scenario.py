"""Scenario files: what a study runs and how the plant differs from the model.

A scenario is a TOML file; the six of the paper ship in ``sim/scenarios``. Loading
is strict: unknown keys, wrong types, unknown elements or CVs, values outside the
bounds of :mod:`sim.limits`, set-points outside the CV limits (unless the entry says
``outside_limits = true``), two mismatch entries for one element at one time and
events after the end of the run raise :class:`~monitor.errors.ConfigError` naming the
file, the key and what is allowed. A ``[[mismatch]]`` holds from its ``at_h`` (default
0: from the start); a later entry for the same element replaces it (factors are
relative to the model, so ``gain = 1`` later is a change back).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from monitor.errors import ConfigError
from monitor.tomlcheck import TableReader, read_toml
from sim import limits
from sim.model import CV_NAMES, CV_UNITS, ELEMENT_NAMES, Element, ModelMatrix, paper_model
from sim.operating_point import PAPER_OPERATING_POINT
from sim.plant_spec import PlantSpec, parse_plant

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
    """How one element of the plant differs from the model (factors, README "Scenario files")."""

    element: str
    gain: float = 1.0
    pole: float = 1.0
    delay: float = 1.0
    delay_add_h: float = 0.0
    time_constant: float = 1.0
    at_h: float = 0.0
    """Plant time (h) from which the plant has these factors (before it: the previous
    entry for the element at an earlier ``at_h``, or the model)."""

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

    def unit_shape(self, times_h: NDArray[np.float64]) -> NDArray[np.float64]:
        """A step's or ramp's course at ``times_h`` (h) for a ``size`` of 1: 0 before
        ``at_h``, then 1 (step) or the hours since ``at_h`` (ramp)."""
        after = times_h >= self.at_h - 1e-12
        if self.kind == "step":
            return after.astype(np.float64)
        out: NDArray[np.float64] = np.where(after, times_h - self.at_h, 0.0)
        return out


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
    plant: PlantSpec = field(default_factory=PlantSpec)

    @property
    def mismatched_elements(self) -> list[str]:
        """Elements whose parameters actually change, in model order."""
        changed = {m.element for m in self.mismatches if m.changes_anything}
        return [name for name in ELEMENT_NAMES if name in changed]

    def plant_model(self, model: ModelMatrix, at_h: float | None = None) -> ModelMatrix:
        """``model`` with the mismatches in force at ``at_h`` (default: once every
        change has happened, the plant at the end of the run)."""
        latest: dict[str, Mismatch] = {}
        for m in sorted(self.mismatches, key=lambda m: m.at_h):
            if at_h is None or m.at_h <= at_h + 1e-12:
                latest[m.element] = m
        return model.with_elements({n: m.apply(model[n]) for n, m in latest.items()})

    def plant_changes(self, model: ModelMatrix) -> tuple[tuple[int, ModelMatrix], ...]:
        """The plant from each sample at which it changes (``[[mismatch]] at_h > 0``):
        ``(n, plant)`` pairs in time order, ``n = round(at_h / T)``; empty when every
        mismatch is there from the start."""
        T = model.sample_time_h
        times = sorted({m.at_h for m in self.mismatches if m.at_h > 0})
        return tuple((round(t / T), self.plant_model(model, t)) for t in times)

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
        times_h = np.asarray(times_h, dtype=float)
        normals = [rng.normal(size=len(times_h)) for _ in self.random_walks]
        out, _ = self.disturbance_chunk(
            times_h, times_h[0] if len(times_h) else 0.0, np.zeros(len(normals)), normals, scale
        )
        return out

    @property
    def random_walks(self) -> tuple[Disturbance, ...]:
        """The random-walk disturbances, in file order (each needs its own draws)."""
        return tuple(d for d in self.disturbances if d.kind == "random_walk")

    def disturbance_chunk(
        self,
        times_h: NDArray[np.float64],
        prev_time_h: float,
        levels: NDArray[np.float64],
        normals: Sequence[NDArray[np.float64]],
        scale: float = 1.0,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The disturbances over consecutive times that continue an earlier chunk.

        Parameters
        ----------
        times_h : (N,) sample times, h, following ``prev_time_h``.
        prev_time_h : time of the sample before ``times_h[0]`` (``times_h[0]`` itself
            for the first chunk: the walk starts at zero there).
        levels : (n_walks,) each random walk's value at ``prev_time_h`` (CV units).
        normals : one (N,) array of standard normal draws per random walk.
        scale : multiplies every disturbance.

        Returns
        -------
        (N, n_cv) disturbance and the (n_walks,) random-walk levels at ``times_h[-1]``.
        """
        out = np.zeros((len(times_h), len(CV_NAMES)))
        new_levels = np.array(levels, dtype=float)
        walk = 0
        for dist in self.disturbances:
            col = CV_NAMES.index(dist.cv)
            if dist.kind in ("step", "ramp"):
                out[:, col] += dist.size * scale * dist.unit_shape(times_h)
            else:
                # Increment over (t_{n-1}, t_n] counted from at_h: zero at t = at_h itself.
                prev = np.concatenate([[prev_time_h], times_h[:-1]])
                elapsed = np.clip(times_h - np.maximum(prev, dist.at_h), 0.0, None)
                steps = normals[walk] * dist.size * scale * np.sqrt(elapsed)
                # Summed from the carried level, in order: chunking cannot change a bit.
                path = np.cumsum(np.concatenate([[levels[walk]], steps]))[1:]
                out[:, col] += path
                if len(path):
                    new_levels[walk] = path[-1]
                walk += 1
        return out, new_levels


def parse_scenario(data: Mapping[str, object], source: str) -> Scenario:
    """Build a :class:`Scenario` from parsed TOML, checking every key, type and bound."""
    top = TableReader(data, source)
    name = top.string("name")
    description = top.string("description", "")
    duration_h = top.number(
        "duration_h", minimum=limits.MIN_DURATION_H, maximum=limits.MAX_DURATION_H
    )
    seed = top.integer("seed", minimum=0, maximum=limits.MAX_SEED)
    op = PAPER_OPERATING_POINT
    span = {cv: float(op.y_max[i] - op.y_min[i]) for i, cv in enumerate(CV_NAMES)}

    noise_tab = top.table("noise")
    noise = {cv: noise_tab.number(cv, 0.0, minimum=0.0, maximum=span[cv]) for cv in CV_NAMES}
    noise_tab.done()

    setpoints = []
    for tab in top.array_of_tables("setpoint"):
        at_h = _event_time(tab, duration_h, default=None)
        values = {cv: tab.number(cv) for cv in CV_NAMES if tab.has(cv)}
        outside = tab.boolean("outside_limits", False)
        tab.done()
        if not values:
            raise ConfigError(f"{source}: {tab.where}: names no CV ({', '.join(CV_NAMES)})")
        for cv, value in values.items():
            i = CV_NAMES.index(cv)
            lo, hi = float(op.y_min[i]), float(op.y_max[i])
            if not outside and not lo <= value <= hi:
                raise tab.error(
                    cv,
                    f"set-point {value:g} is outside the CV limits [{lo:g}, {hi:g}] "
                    f"({CV_UNITS[cv]}); add outside_limits = true if that is meant",
                )
            if abs(value - float(op.y0[i])) > 10 * span[cv]:
                raise tab.error(
                    cv,
                    f"set-point {value:g} is more than 10 ranges from the limits; expected "
                    f"{lo - 10 * span[cv]:g} ... {hi + 10 * span[cv]:g}",
                )
        setpoints.append(SetpointChange(at_h=at_h, values=values))

    mismatches = []
    seen: dict[tuple[str, float], str] = {}
    factor = {"minimum": limits.FACTOR_MIN, "maximum": limits.FACTOR_MAX}
    for tab in top.array_of_tables("mismatch"):
        element = tab.string("element", choices=ELEMENT_NAMES)
        at_h = _event_time(tab, duration_h, default=0.0)
        if (element, at_h) in seen:
            raise tab.error(
                "element",
                f"{element} already has an entry at {at_h:g} h ({seen[element, at_h]}); "
                "one [[mismatch]] per element and at_h: put all its factors in that entry",
            )
        seen[element, at_h] = tab.where
        max_delay = limits.MAX_PREDICTION_HORIZON * limits.SAMPLE_TIME_H
        m = Mismatch(
            element=element,
            gain=tab.number("gain", 1.0, **factor),
            pole=tab.number("pole", 1.0, **factor),
            delay=tab.number("delay", 1.0, minimum=0.0, maximum=limits.FACTOR_MAX),
            delay_add_h=tab.number("delay_add_h", 0.0, minimum=-max_delay, maximum=max_delay),
            time_constant=tab.number("time_constant", 1.0, **factor),
            at_h=at_h,
        )
        tab.done()
        mismatches.append(m)

    disturbances = []
    for tab in top.array_of_tables("disturbance"):
        cv = tab.string("cv", choices=CV_NAMES)
        kind = tab.string("kind", choices=DISTURBANCE_KINDS)
        at_h = _event_time(tab, duration_h, default=0.0)
        low = 0.0 if kind == "random_walk" else -10 * span[cv]
        size = tab.number("size", minimum=low, maximum=10 * span[cv])
        tab.done()
        disturbances.append(Disturbance(cv=cv, kind=kind, at_h=at_h, size=size))
    plant = parse_plant(top, duration_h, source)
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
        plant=plant,
    )
    check_delays(scenario, limits.MAX_PREDICTION_HORIZON)
    return scenario


def _event_time(tab: TableReader, duration_h: float, default: float | None) -> float:
    at_h = tab.number("at_h", default, minimum=0.0)
    if at_h >= duration_h:
        raise tab.error(
            "at_h",
            f"{at_h:g} h is not within the run (expected 0 <= at_h < duration_h = "
            f"{duration_h:g} h)",
        )
    return at_h


def check_delays(scenario: Scenario, horizon: int, horizon_key: str = "") -> None:
    """Every mismatched delay must be >= 0 and within ``horizon`` samples.

    ``horizon_key`` names where the horizon comes from (e.g. a config file's
    ``controller.prediction_horizon``) in the message.
    """
    model = paper_model()
    max_h = horizon * model.sample_time_h
    where = f" ({horizon_key})" if horizon_key else ""
    for n, m in enumerate(scenario.mismatches):
        th = model[m.element].th * m.delay + m.delay_add_h
        key = "delay_add_h" if m.delay_add_h else "delay"
        if th < 0:
            raise ConfigError(
                f"{scenario.source}: mismatch[{n}].{key}: "
                f"gives a negative delay for {m.element} ({th:g} h); expected >= 0"
            )
        if th > max_h:
            raise ConfigError(
                f"{scenario.source}: mismatch[{n}].{key}: gives {m.element} a delay of "
                f"{th:g} h, beyond the prediction horizon of {horizon} samples{where}: "
                f"expected at most {max_h:g} h"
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
        return parse_scenario(read_toml(path), str(path))
    raise ConfigError(
        f"unknown scenario {text_name!r}: not a file, and the bundled ones are "
        f"{', '.join(bundled_scenarios())}"
    )
