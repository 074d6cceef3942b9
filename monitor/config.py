"""The configuration file (``mpm.toml``): ``[controller]``, ``[analysis]``, ``[zenoh]``,
``[monitor]`` tables.

The package ships the defaults in ``monitor/data/mpm.toml``; a user file overrides
any subset of keys. Every key is checked: unknown keys and wrong types raise
:class:`~monitor.errors.ConfigError` naming the file and the key.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from monitor.tomlcheck import TableReader, read_toml
from monitor.wire.transport import ZenohSettings, parse_zenoh_table
from sim import limits
from sim.model import CV_NAMES, MV_NAMES
from sim.mpc import ControllerSettings
from sim.operating_point import PAPER_OPERATING_POINT

__all__ = ["AnalysisConfig", "Config", "MonitorSettings", "default_config_text", "load_config"]

PERCENT_CVS = ("PSE", "LOAD")
MAX_WEIGHT = 1e4
"""Largest CV or MV weight (per unit; the defaults are at most 100): beyond it the QP's
Hessian loses the precision of float64."""


@dataclass(frozen=True)
class AnalysisConfig:
    """What the study and the daemon run on a window, and each plugin's options.

    ``options[kind][name]`` holds the ``[analysis.<kind>.<name>]`` table as written,
    ``kind`` one of ``excitation_checks``, ``detectors``, ``updaters``; each plugin's
    ``from_config`` parses it into its options dataclass (:mod:`monitor.plugin_options`),
    where the defaults and the checks of its keys live.
    """

    detector: str = "sensitivity"
    updater: str = "sqp"
    excitation: str = "setpoint_energy"
    options: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)

    def options_for(self, kind: str, name: str) -> dict[str, Any]:
        """A copy of plugin ``name``'s table (empty when the file has none)."""
        return dict(self.options.get(kind, {}).get(name, {}))


PLUGIN_KINDS = ("excitation_checks", "detectors", "updaters")


@dataclass(frozen=True)
class MonitorSettings:
    """The daemon's schedule and window (``[monitor]``), plant time in hours.

    ``window_h``: the analysis window; ``warmup_h``: how long the model state must
    be propagated from an unknown start before it is trusted (and the extra MV
    history the ring buffer keeps before the window); ``check_interval_h``: the
    cadence of the excitation check; ``min_response_h``: response needed after the
    last set-point move before a window is analysed; ``max_interval_h``: analyse at
    least this often while excitation passes, even without a new move;
    ``analysis_workers``: analysis processes (0: one analysis thread in the monitor's
    own process, the default; the process pool is opt-in until its interaction with
    several monitors sharing plants is understood).
    """

    window_h: float = 5.0
    warmup_h: float = 6.0
    check_interval_h: float = 1.0 / 6.0
    min_response_h: float = 0.5
    max_interval_h: float = 1.0
    reorder_samples: int = 6
    plants: str = "*"
    approver: str = ""
    analysis_workers: int = 0


@dataclass(frozen=True)
class Config:
    """The whole configuration, resolved to model units."""

    controller: ControllerSettings
    analysis: AnalysisConfig
    source: str
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    monitor: MonitorSettings = field(default_factory=MonitorSettings)
    max_change_factor: float = 10.0
    """``[controller] max_change_factor``: the largest factor an approved gain, pole or
    delay may move by from the model in force unless the approval says ``large``."""

    def with_plugins(self, detector: str | None, updater: str | None) -> tuple[Config, list[str]]:
        """This configuration with the ``--detector``/``--updater`` flags given applied,
        and the names of the flags that were (so errors can point at them)."""
        given: dict[str, Any] = {
            k: v for k, v in (("detector", detector), ("updater", updater)) if v
        }
        if not given:
            return self, []
        return replace(self, analysis=replace(self.analysis, **given)), list(given)


def default_config_text() -> str:
    """The packaged ``mpm.toml``."""
    return (resources.files("monitor") / "data" / "mpm.toml").read_text()


def _merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _per_name(tab: TableReader, key: str, names: tuple[str, ...]) -> tuple[float, ...]:
    sub = tab.table(key)
    values = tuple(sub.number(n, minimum=0.0, maximum=MAX_WEIGHT) for n in names)
    sub.done()
    return values


def _controller(tab: TableReader) -> tuple[ControllerSettings, float]:
    units = tab.string("cv_weight_units", choices=("fraction", "percent"))
    wy = list(_per_name(tab, "cv_weights", CV_NAMES))
    if units == "percent":
        wy = [w * 100.0 if cv in PERCENT_CVS else w for w, cv in zip(wy, CV_NAMES, strict=True)]
    paper_w = _per_name(tab, "mv_weights", MV_NAMES)
    reading = tab.string("mv_weight_reading", choices=("rate", "target"))
    rate = _per_name(tab, "mv_rate_weights", MV_NAMES)
    extra = _per_name(tab, "mv_target_weights", MV_NAMES)
    targets = tab.table("mv_targets")
    op = PAPER_OPERATING_POINT
    u_target = tuple(
        targets.number(n, minimum=float(op.u_min[j]), maximum=float(op.u_max[j]))
        for j, n in enumerate(MV_NAMES)
    )
    targets.done()
    if reading == "rate":
        wdu, wu = paper_w, extra
    else:
        wdu = rate
        wu = tuple(w + e for w, e in zip(paper_w, extra, strict=True))
    if not any(wdu):
        raise tab.error("mv_rate_weights", "at least one MV-move weight must be > 0")
    horizon = tab.integer("prediction_horizon", minimum=1, maximum=limits.MAX_PREDICTION_HORIZON)
    control_horizon = tab.integer("control_horizon", minimum=1, maximum=horizon)
    block = tab.integer("block", minimum=1, maximum=control_horizon)
    if -(-control_horizon // block) > limits.MAX_FREE_MOVES:
        raise tab.error(
            "block",
            f"control_horizon / block gives {-(-control_horizon // block)} free moves per MV; "
            f"expected at most {limits.MAX_FREE_MOVES} (raise block or lower control_horizon)",
        )
    steps = _constraint_steps(tab, horizon)
    gain = tab.number("offset_gain", minimum=0.0, maximum=1.0)
    max_change = tab.number("max_change_factor", 10.0, exclusive_minimum=1.0, maximum=1e6)
    settings = ControllerSettings(
        prediction_horizon=horizon,
        control_horizon=control_horizon,
        block=block,
        wy=tuple(wy),
        wdu=wdu,
        wu=wu,
        u_target=u_target,
        offset=tab.string("offset", choices=("bias", "filtered")),
        offset_gain=(gain,) * len(CV_NAMES),
        soft_quadratic=tab.number("cv_soft_quadratic", exclusive_minimum=0.0, maximum=1e20),
        soft_linear=tab.number("cv_soft_linear", minimum=0.0, maximum=1e12),
        constrained_steps=steps,
        backend=tab.string("qp_backend", choices=("daqp", "osqp")),
        tolerance=tab.number("qp_tolerance", exclusive_minimum=0.0, maximum=1e-2),
        osqp_tolerance=tab.number("osqp_tolerance", exclusive_minimum=0.0, maximum=1e-2),
    )
    tab.done()
    return settings, max_change


def _constraint_steps(tab: TableReader, horizon: int) -> tuple[int, ...]:
    """The ``[first, last, stride]`` segments as sorted prediction steps within the horizon."""
    raw = tab.raw("cv_constraint_steps")
    if not isinstance(raw, list):
        raise tab.error(
            "cv_constraint_steps", "expected a list of [first, last, stride] integer segments"
        )
    steps: set[int] = set()
    for seg in raw:
        if (
            not isinstance(seg, list)
            or len(seg) != 3
            or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in seg)
        ):
            raise tab.error(
                "cv_constraint_steps",
                f"segment {seg!r} is not [first, last, stride] of integers > 0",
            )
        steps.update(range(seg[0], min(seg[1], horizon) + 1, seg[2]))
        if len(steps) > limits.MAX_CONSTRAINED_STEPS:
            raise tab.error(
                "cv_constraint_steps",
                f"more than {limits.MAX_CONSTRAINED_STEPS} constrained prediction steps; "
                "use a larger stride",
            )
    return tuple(sorted(steps))


def _analysis(tab: TableReader) -> AnalysisConfig:
    detector = tab.string("detector")
    updater = tab.string("updater")
    excitation = tab.string("excitation")
    options: dict[str, dict[str, dict[str, Any]]] = {}
    for kind in PLUGIN_KINDS:
        kind_tab = tab.table(kind)
        options[kind] = {}
        for name in list(kind_tab.data):
            sub = kind_tab.raw(name)
            if not isinstance(sub, dict):
                raise kind_tab.error(name, "expected a table of plugin options")
            options[kind][name] = dict(sub)
        kind_tab.done()
    tab.done()
    return AnalysisConfig(
        detector=detector, updater=updater, excitation=excitation, options=options
    )


def _monitor(tab: TableReader) -> MonitorSettings:
    d = MonitorSettings()
    settings = MonitorSettings(
        window_h=tab.number("window_h", d.window_h, exclusive_minimum=0.0),
        warmup_h=tab.number("warmup_h", d.warmup_h, minimum=0.0),
        check_interval_h=tab.number("check_interval_h", d.check_interval_h, exclusive_minimum=0.0),
        min_response_h=tab.number("min_response_h", d.min_response_h, minimum=0.0),
        max_interval_h=tab.number("max_interval_h", d.max_interval_h, exclusive_minimum=0.0),
        reorder_samples=tab.integer("reorder_samples", d.reorder_samples, minimum=1),
        plants=tab.string("plants", d.plants),
        approver=tab.string("approver", d.approver),
        analysis_workers=tab.integer("analysis_workers", d.analysis_workers, minimum=0),
    )
    if settings.min_response_h >= settings.window_h:
        raise tab.error("min_response_h", "must be shorter than window_h")
    tab.done()
    return settings


def load_config(path: str | Path | None = None) -> Config:
    """The packaged defaults, overridden by the file at ``path`` if given."""
    data = read_toml("<bundled>/mpm.toml", text=default_config_text())
    source = "<bundled>/mpm.toml"
    if path is not None:
        user = read_toml(path)
        source = str(path)
        top = TableReader(user, source)
        for key in ("controller", "analysis", "zenoh", "monitor"):
            top.table(key)
        top.done()
        data = _merge(data, user)
    top = TableReader(data, source)
    controller_tab = top.table("controller")
    controller, max_change = _controller(controller_tab)
    analysis = _analysis(top.table("analysis"))
    zenoh = parse_zenoh_table(top.table("zenoh"))
    monitor = _monitor(top.table("monitor"))
    top.done()
    return Config(
        controller=controller,
        analysis=analysis,
        source=source,
        zenoh=zenoh,
        monitor=monitor,
        max_change_factor=max_change,
    )
