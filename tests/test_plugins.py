"""The plugin host: entry-point discovery, per-plugin isolation, building.

Out-of-tree plugins live in ``tests/plugins/`` (see ``tests/plugin_fixtures.py``):
``mpm-flatline`` works, ``mpm-broken``'s entry points fail at import, registration and
validation. ``mpm plugins`` itself is tested in ``tests/test_plugins_command.py``.
Plugins that exercise one failure each are small classes defined here and passed to
``get_plugin_manager(plugins=...)``.

The built-in plugins are loaded through the same entry points, and they may be broken
or missing while they are being written; the tests therefore assert on their own
plugins only (and, where it matters, hide the built-ins by filtering the entry points).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from monitor import hookimpl
from monitor.config import load_config
from monitor.errors import ConfigError, PluginError
from monitor.plugin_manager import PluginHost, PluginRunError, get_plugin_manager
from monitor.types import DetectionResult, DetectorSpec, ExcitationResult, UpdaterSpec
from monitor.window import Window
from sim.lti import ElementState
from sim.model import ELEMENT_NAMES, paper_model
from sim.operating_point import PAPER_OPERATING_POINT
from tests.plugin_fixtures import GOOD


def synthetic_window(
    rng: np.random.Generator, *, g11_error: float = 0.0, flat_mv: int | None = None
) -> Window:
    """Open-loop PRBS-like MV moves on the paper model; CVs = model output (+ a g11 error).

    ``g11_error`` adds that fraction of element g11's own output to PSE, i.e. a relative
    gain error of g11; ``flat_mv`` holds that MV at its operating point.
    """
    model, op = paper_model(), PAPER_OPERATING_POINT
    n, hold = 1500, 30
    levels = rng.choice([-1.0, 1.0], size=(n // hold + 1, 3)) * np.array([10.0, 5.0, 10.0])
    du = np.repeat(levels, hold, axis=0)[:n]
    if flat_mv is not None:
        du[:, flat_mv] = 0.0
    t_h = np.asarray(np.arange(n) * model.sample_time_h, dtype=np.float64)
    r = np.tile(op.y0, (n, 1))
    base = Window(t_h, op.u0 + du, r.copy(), r, model, ElementState.zeros(model), op.u0, op.y0)
    y = np.asarray(base.yhat + rng.normal(size=(n, 3)) * [1e-4, 1e-3, 0.05], dtype=np.float64)
    y[:, 0] += g11_error * base.element_outputs[:, 0, 0]
    return Window(t_h, base.u, y, r, model, ElementState.zeros(model), op.u0, op.y0)


class Registers:
    """A direct test plugin registering the given detector specs."""

    def __init__(self, *specs: DetectorSpec) -> None:
        self.specs = specs

    @hookimpl
    def mpm_register_detectors(self, register: Callable[[DetectorSpec], None]) -> None:
        for spec in self.specs:
            register(spec)


def detector_spec(name: str, detect: Callable[..., Any]) -> DetectorSpec:
    """A spec whose detector calls ``detect(window, excitation)``."""

    class _Detector:
        def __init__(self) -> None:
            self.name = name

        def detect(self, window: Window, excitation: ExcitationResult) -> Any:
            return detect(window, excitation)

    return DetectorSpec(name, lambda options: _Detector())


def returns_none(options: Any) -> Any:
    """A factory that builds nothing (the wrong type for every kind)."""
    return None


def failures_of(host: PluginHost, plugin: str) -> list[tuple[str, str]]:
    return [(f.stage, f.error) for f in host.failures if f.plugin == plugin]


# -- discovery and selection ---------------------------------------------------------


def test_fresh_host_per_call_and_nothing_without_entry_points() -> None:
    a, b = get_plugin_manager(load_entrypoints=False), get_plugin_manager(load_entrypoints=False)
    assert a is not b and a.plugin_manager is not b.plugin_manager
    assert (a.detectors, a.updaters, a.excitation_checks, a.failures) == ({}, {}, {}, [])


@pytest.mark.usefixtures("flatline_installed")
def test_out_of_tree_plugin_is_found_through_its_entry_point() -> None:
    host = get_plugin_manager()
    assert "flatline" in host.detectors and "flatline_std" in host.excitation_checks
    source = host.source_of("detector", "flatline")
    assert (source.plugin, source.distribution, source.version, source.module) == (
        "flatline",
        "mpm-flatline",
        "0.1",
        "mpm_flatline",
    )
    assert source.path is not None and Path(source.path).is_relative_to(GOOD)
    [row] = [r for r in host.plugins_info() if r.source.plugin == "flatline"]
    assert row.loaded
    assert dict(row.contributions) == {
        "excitation_check": ("flatline_std",),
        "detector": ("flatline",),
    }
    assert failures_of(host, "flatline") == []


def test_without_the_dist_info_the_plugin_is_absent() -> None:
    assert "flatline" not in get_plugin_manager().detectors


@pytest.mark.usefixtures("flatline_installed")
def test_configuration_selects_and_configures_the_plugin(tmp_path: Path) -> None:
    (tmp_path / "mpm.toml").write_text(
        '[analysis]\ndetector = "flatline"\nexcitation = "flatline_std"\n'
        "[analysis.detectors.flatline]\nthreshold = 0.3\n"
    )
    analysis = load_config(tmp_path / "mpm.toml").analysis
    host = get_plugin_manager()
    check = host.build_excitation_check(analysis.excitation)
    detector = host.build_detector(analysis.detector, analysis.options["detectors"]["flatline"])
    assert detector.wrapped.threshold == 0.3

    rng = np.random.default_rng(7)
    nominal = synthetic_window(rng)
    result = detector.detect(nominal, check.check(nominal))
    assert isinstance(result, DetectionResult) and set(result.elements) == set(ELEMENT_NAMES)
    assert result.flagged == []

    faulty = synthetic_window(rng, g11_error=0.5)
    result = detector.detect(faulty, check.check(faulty))
    assert result.flagged == ["g11"]
    assert result.elements["g11"].score == pytest.approx(0.5, abs=0.05)
    assert result.as_dict()["elements"]["g11"]["verdict"] == "mismatch"


@pytest.mark.usefixtures("flatline_installed")
def test_flat_mv_gives_insufficient_excitation() -> None:
    host = get_plugin_manager()
    window = synthetic_window(np.random.default_rng(3), g11_error=0.5, flat_mv=2)
    excitation = host.build_excitation_check("flatline_std").check(window)
    assert not excitation.ok and not excitation.mv_ok("SFW") and excitation.mv_ok("CFF")
    result = host.build_detector("flatline").detect(window, excitation)
    verdicts = {n: v.verdict for n, v in result.elements.items()}
    assert {n for n, v in verdicts.items() if v == "insufficient_excitation"} == {
        "g13",
        "g23",
        "g33",
    }
    assert result.flagged == ["g11"]


@pytest.mark.usefixtures("flatline_installed")
def test_bad_option_is_the_users_config_error_not_a_plugin_error() -> None:
    with pytest.raises(ConfigError, match="treshold") as info:
        get_plugin_manager().build_detector("flatline", {"treshold": 0.3})
    assert not isinstance(info.value, PluginError)


def test_unknown_name_lists_what_is_available() -> None:
    host = get_plugin_manager(
        load_entrypoints=False,
        plugins=[("p", Registers(detector_spec("alpha", print), detector_spec("beta", print)))],
    )
    with pytest.raises(PluginError, match=r"no detector named 'gamma'; available: alpha, beta"):
        host.build_detector("gamma")
    with pytest.raises(PluginError, match=r"no updater named 'sqp'; available: none"):
        host.build_updater("sqp")


# -- load-time isolation ---------------------------------------------------------------


@pytest.mark.usefixtures("broken_installed")
def test_broken_entry_points_are_reported_and_the_others_still_load() -> None:
    host = get_plugin_manager()
    [(stage, error)] = failures_of(host, "broken_import")
    assert stage == "import" and "RuntimeError" in error and "broken on purpose" in error
    [(stage, error)] = failures_of(host, "broken_register")
    assert stage == "register" and "KeyError" in error
    [(stage, error)] = failures_of(host, "misspelt")
    assert stage == "validate" and "did you mean 'mpm_register_detectors'" in error
    # the failing hookimpl contributes nothing, the same plugin's other hook still counts
    assert "half_registered" not in host.detectors
    assert "broken_register_check" in host.excitation_checks
    # a plugin that fails validation is not used at all, not even its valid hook
    assert "misspelt_updater" not in host.updaters
    loaded = {r.source.plugin: r.loaded for r in host.plugins_info()}
    assert loaded["broken_import"] is False and loaded["misspelt"] is False
    assert "flatline" in host.detectors and failures_of(host, "flatline") == []
    host.plugin_manager.check_pending()  # what is left registered is consistent
    with pytest.raises(PluginError, match=r"failed to load: .*broken_import.*misspelt"):
        host.build_detector("misspelt_detector")


def test_raising_register_hook_does_not_stop_the_next_plugin() -> None:
    class Raises:
        @hookimpl
        def mpm_register_detectors(self, register: Callable[[DetectorSpec], None]) -> None:
            register(detector_spec("early", print))
            raise ValueError("boom")

    host = get_plugin_manager(
        load_entrypoints=False,
        plugins=[("raises", Raises()), ("fine", Registers(detector_spec("fine", print)))],
    )
    assert list(host.detectors) == ["fine"]
    assert failures_of(host, "raises") == [("register", "mpm_register_detectors: ValueError: boom")]


def test_register_rejects_a_spec_of_the_wrong_kind() -> None:
    class WrongKind:
        @hookimpl
        def mpm_register_detectors(self, register: Callable[[Any], None]) -> None:
            register(UpdaterSpec("oops", returns_none))

    host = get_plugin_manager(load_entrypoints=False, plugins=[("wrong", WrongKind())])
    assert host.detectors == {} and host.updaters == {}
    [(stage, error)] = failures_of(host, "wrong")
    assert stage == "register" and "takes a DetectorSpec, got UpdaterSpec" in error


def test_duplicate_names_keep_the_first_and_name_both_providers() -> None:
    host = get_plugin_manager(
        load_entrypoints=False,
        plugins=[
            ("first", Registers(detector_spec("same", print))),
            ("second", Registers(detector_spec("same", print), detector_spec("other", print))),
        ],
    )
    assert host.source_of("detector", "same").plugin == "first"
    assert host.source_of("detector", "other").plugin == "second"
    [(stage, error)] = failures_of(host, "second")
    assert stage == "register" and "'first'" in error and "'second'" in error
    assert failures_of(host, "first") == []


@pytest.mark.usefixtures("flatline_installed")
def test_an_installed_plugin_wins_a_duplicate_over_a_direct_one() -> None:
    host = get_plugin_manager(plugins=[("late", Registers(detector_spec("flatline", print)))])
    assert host.source_of("detector", "flatline").distribution == "mpm-flatline"
    assert [stage for stage, _ in failures_of(host, "late")] == ["register"]


def test_misspelt_hookimpl_is_a_failure_of_that_plugin_only() -> None:
    class Misspelt:
        @hookimpl
        def mpm_register_detector(self, register: Callable[[DetectorSpec], None]) -> None:
            register(detector_spec("never", print))

    host = get_plugin_manager(
        load_entrypoints=False,
        plugins=[("typo", Misspelt()), ("fine", Registers(detector_spec("fine", print)))],
    )
    assert list(host.detectors) == ["fine"]
    [(stage, error)] = failures_of(host, "typo")
    assert stage == "validate" and "'mpm_register_detector'" in error
    assert host.plugin_manager.get_plugin("typo") is None
    assert [r.loaded for r in host.plugins_info()] == [False, True]


def test_hookimpl_asking_for_an_unknown_argument_fails_validation() -> None:
    class BadArgs:
        @hookimpl
        def mpm_register_detectors(self, register: Any, window: Any) -> None:
            raise AssertionError("never called")

    host = get_plugin_manager(load_entrypoints=False, plugins=[("badargs", BadArgs())])
    [(stage, error)] = failures_of(host, "badargs")
    assert stage == "validate" and "window" in error


# -- build and run-time isolation ---------------------------------------------------------


def explode(window: Window, excitation: ExcitationResult) -> Any:
    return 1 / 0


def test_failing_factory_is_a_plugin_error_naming_the_plugin() -> None:
    def factory(options: Any) -> Any:
        raise RuntimeError("cannot build")

    plugins = [
        ("maker", Registers(DetectorSpec("bad", factory), DetectorSpec("odd", returns_none)))
    ]
    host = get_plugin_manager(load_entrypoints=False, plugins=plugins)
    with pytest.raises(PluginError, match=r"plugin 'maker'.*RuntimeError: cannot build"):
        host.build_detector("bad")
    with pytest.raises(PluginError, match=r"returned NoneType, not a detector"):
        host.build_detector("odd")
    assert [stage for stage, _ in failures_of(host, "maker")] == ["build", "build"]


def test_detector_raising_at_run_time_is_isolated_and_recorded() -> None:
    host = get_plugin_manager(
        load_entrypoints=False,
        plugins=[("boom", Registers(detector_spec("explodes", explode)))],
    )
    detector = host.build_detector("explodes")
    window = synthetic_window(np.random.default_rng(1))
    for _ in range(2):
        with pytest.raises(PluginRunError, match=r"detector 'explodes'.*ZeroDivisionError") as info:
            detector.detect(window, ExcitationResult("none", {}))
    err = info.value
    assert isinstance(err, PluginError) and isinstance(err.__cause__, ZeroDivisionError)
    assert (err.kind, err.name, err.plugin) == ("detector", "explodes", "boom")
    assert [stage for stage, _ in failures_of(host, "boom")] == ["run", "run"]
    assert host.run_failure_counts["detector:explodes"] == 2


def test_wrong_result_type_is_a_run_failure() -> None:
    host = get_plugin_manager(
        load_entrypoints=False, plugins=[("lazy", Registers(detector_spec("lazy", print)))]
    )
    with pytest.raises(PluginRunError, match="returned NoneType, not DetectionResult"):
        host.build_detector("lazy").detect(
            synthetic_window(np.random.default_rng(2)), ExcitationResult("none", {})
        )
    assert failures_of(host, "lazy")[0][0] == "run"


def test_keyboard_interrupt_is_not_swallowed() -> None:
    def interrupt(window: Window, excitation: ExcitationResult) -> Any:
        raise KeyboardInterrupt

    host = get_plugin_manager(
        load_entrypoints=False, plugins=[("ctrlc", Registers(detector_spec("ctrlc", interrupt)))]
    )
    with pytest.raises(KeyboardInterrupt):
        host.build_detector("ctrlc").detect(
            synthetic_window(np.random.default_rng(4)), ExcitationResult("none", {})
        )
    assert host.failures == []
