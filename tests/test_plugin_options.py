"""Plugin options typed once: every built-in's options dataclass, its checks and defaults.

Each built-in plugin keeps its options in one frozen :class:`PluginOptions` dataclass
(defaults and checks there only), is built as ``Plugin(options)`` or from its
configuration table by ``Plugin.from_config`` (the factory it registers), and a bad
key of its table in a real ``mpm.toml`` is one line naming the file and the key.

The defaults are compared with ``tests/reference/plugin-defaults-f05f989.json``,
computed (not typed) from the code before the dataclasses, at commit f05f989::

    git archive f05f989 plugins monitor sim | tar -x -C OLD
    PYTHONPATH=OLD python -c '... dict(Plugin({}).options) for each built-in ...'
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from monitor.analysis import check_plugin_tables
from monitor.config import load_config
from monitor.errors import ConfigError
from monitor.plugin_manager import PluginHost, get_plugin_manager
from monitor.plugin_options import OptionError, PluginOptions, switch
from plugins.sensitivity import SensitivityDetector, SensitivityOptions

BEFORE = Path(__file__).parent / "reference" / "plugin-defaults-f05f989.json"
TABLES = ("excitation_checks", "detectors", "updaters")


@pytest.fixture(scope="module")
def host() -> PluginHost:
    return get_plugin_manager()


def builtins(host: PluginHost) -> dict[str, Any]:
    """``{"<kind>.<name>": spec}`` of every plugin the host's own distribution provides."""
    specs = {
        "excitation_checks": host.excitation_checks,
        "detectors": host.detectors,
        "updaters": host.updaters,
    }
    kinds = {"excitation_checks": "excitation_check", "detectors": "detector"}
    return {
        f"{table}.{name}": spec
        for table, named in specs.items()
        for name, spec in named.items()
        if host.source_of(kinds.get(table, "updater"), name).distribution == "mpm-monitor"  # type: ignore[arg-type]
    }


def plugin_class(spec: Any) -> type:
    """The class whose ``from_config`` the spec registers (the convention's factory)."""
    factory = spec.factory
    assert getattr(factory, "__name__", "") == "from_config", factory
    cls = factory.__self__
    assert isinstance(cls, type)
    return cls


def options_type(cls: type) -> type[PluginOptions]:
    built = cls()
    assert isinstance(built.options, PluginOptions)
    return type(built.options)


def test_every_builtin_is_covered(host: PluginHost) -> None:
    assert set(builtins(host)) == set(json.loads(BEFORE.read_text()))


def test_every_builtin_follows_one_constructor_convention(host: PluginHost) -> None:
    for key, spec in builtins(host).items():
        cls = plugin_class(spec)
        opts_type = options_type(cls)
        assert dataclasses.is_dataclass(opts_type) and opts_type.__dataclass_params__.frozen  # type: ignore[attr-defined]
        assert cls.from_config({}).options == opts_type(), key
        given = opts_type.parse({})
        assert cls(given).options is given, key
        with pytest.raises(TypeError, match="from_config"):
            cls({})  # a plain table belongs in from_config
        with pytest.raises(dataclasses.FrozenInstanceError):
            given.threshold = 1.0  # type: ignore[attr-defined,misc]


def test_defaults_are_those_of_the_code_before_the_dataclasses(host: PluginHost) -> None:
    before = json.loads(BEFORE.read_text())
    for key, spec in builtins(host).items():
        defaults = options_type(plugin_class(spec)).defaults()
        # JSON has lists for tuples and 1/0 where a switch is now a bool: compare by value.
        now = json.loads(json.dumps(defaults))
        assert now == before[key], key
        assert all(type(v) is not list for v in defaults.values()), key  # hashable, frozen


def test_the_config_tables_defaults_come_from_the_dataclass(host: PluginHost) -> None:
    """The bundled ``mpm.toml`` sets no option: what runs is the dataclass's defaults."""
    config = load_config()
    for key, spec in builtins(host).items():
        table, name = key.split(".")
        assert config.analysis.options_for(table, name) == {}, key
        built = spec.factory(config.analysis.options_for(table, name))
        assert built.options == type(built.options)(), key


def write_table(tmp_path: Path, key: str, option: str, value: str) -> Path:
    path = tmp_path / f"{key}.{option}.toml"
    path.write_text(f"[analysis.{key}]\n{option} = {value}\n", encoding="utf-8")
    return path


def table_error(host: PluginHost, path: Path) -> str:
    config = load_config(path)
    with pytest.raises(ConfigError) as err:
        check_plugin_tables(config.analysis, host, source=config.source)
    return str(err.value)


def test_an_unknown_key_in_each_table_names_file_and_key(host: PluginHost, tmp_path: Path) -> None:
    for key, spec in builtins(host).items():
        first = dataclasses.fields(options_type(plugin_class(spec)))[0].name
        misspelt = first[:-1] + first[-1].upper() + "x"
        path = write_table(tmp_path, key, misspelt, "1")
        message = table_error(host, path)
        assert message.startswith(f"{path}: analysis.{key}.{misspelt}: unknown option"), message
        assert f"did you mean {first!r}" in message and "\n" not in message


def test_a_wrong_type_for_any_option_names_file_and_key(host: PluginHost, tmp_path: Path) -> None:
    """Every field of every built-in refuses a TOML table (no check takes one)."""
    for key, spec in builtins(host).items():
        for field in dataclasses.fields(options_type(plugin_class(spec))):
            path = write_table(tmp_path, key, field.name, "{ x = 1 }")
            message = table_error(host, path)
            assert message.startswith(f"{path}: analysis.{key}.{field.name}: "), message
            assert "\n" not in message


OUT_OF_RANGE = [
    ("excitation_checks.setpoint_energy", "min_explained", "1.5"),
    ("excitation_checks.setpoint_energy", "n_time_constants", "0"),
    ("detectors.sensitivity", "threshold", "-0.1"),
    ("detectors.sensitivity", "confidence", "1.0"),
    ("detectors.sensitivity", "step_rivals", "2"),
    ("detectors.partial_correlation", "bound_level", "0.3"),
    ("detectors.partial_correlation", "lags", "[0, 60]"),
    ("detectors.cross_correlation", "ar_order", "0"),
    ("updaters.sqp", "holdout_fraction", "0.9"),
    ("updaters.closed_loop_id", "max_iter", "0"),
]


@pytest.mark.parametrize(("key", "option", "value"), OUT_OF_RANGE)
def test_an_out_of_range_value_names_file_and_key(
    host: PluginHost, tmp_path: Path, key: str, option: str, value: str
) -> None:
    path = write_table(tmp_path, key, option, value)
    message = table_error(host, path)
    assert message.startswith(f"{path}: analysis.{key}.{option}: "), message
    assert "expected" in message or "need" in message, message


def test_a_confidence_is_a_probability_strictly_between_0_and_1(
    host: PluginHost, tmp_path: Path
) -> None:
    for value in ("0.0", "1.0", "2.0"):
        message = table_error(
            host, write_table(tmp_path, "detectors.sensitivity", "confidence", value)
        )
        assert "analysis.detectors.sensitivity.confidence: expected a number in (0, 1)" in message


def test_direct_construction_is_checked_as_the_configuration_is() -> None:
    with pytest.raises(OptionError) as err:
        SensitivityOptions(threshold=-1.0)
    assert (err.value.plugin, err.value.key) == ("sensitivity", "threshold")
    assert SensitivityDetector(SensitivityOptions(ar_order=3)).options.ar_order == 3


def test_switches_take_the_older_files_integers() -> None:
    opts = SensitivityOptions.parse({"drift_term": 0, "step_rivals": True})
    assert opts.drift_term is False and opts.step_rivals is True
    for bad in (2, 0.5, "yes"):
        with pytest.raises((TypeError, ValueError)):
            switch()(bad)


def test_the_mapping_view_is_the_dataclass() -> None:
    opts = SensitivityOptions.parse({"threshold": 0.2})
    assert dict(opts) == dataclasses.asdict(opts)
    assert opts["threshold"] == opts.threshold == 0.2 and opts.get("no_such_key") is None
    assert {**opts, "step_rivals": False}["step_rivals"] is False
    with pytest.raises(KeyError):
        opts["no_such_key"]


def test_mpm_study_stops_on_a_bad_builtin_key(tmp_path: Path) -> None:
    """In a real process: exit 2, one line naming the file and the key, before any run."""
    path = write_table(tmp_path, "detectors.sensitivity", "treshold", "0.2")
    mpm = str(Path(sys.executable).parent / "mpm")
    proc = subprocess.run(
        [mpm, "study", "gain-g21", "--config", str(path), "-q"],
        capture_output=True, text=True, check=False, timeout=300,
        env={**os.environ, "RERUN": "off"}, cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    [line] = proc.stderr.strip().splitlines()
    assert line.startswith(f"mpm: error: {path}: analysis.detectors.sensitivity.treshold: ")
    assert "did you mean 'threshold'" in line


def test_mpm_plugins_lists_each_builtins_defaults_from_its_dataclass(host: PluginHost) -> None:
    from monitor.cli.plugins import format_report, plugins_report

    report = plugins_report(host, load_config().analysis, "<bundled>/mpm.toml")
    listed = {
        f"{c['kind']}:{c['name']}": c["options"]
        for p in report["plugins"]
        for c in p["contributions"]
    }
    kinds = {
        "excitation_checks": "excitation_check",
        "detectors": "detector",
        "updaters": "updater",
    }
    for key, spec in builtins(host).items():
        table, name = key.split(".")
        defaults = options_type(plugin_class(spec)).defaults()
        assert listed[f"{kinds[table]}:{name}"] == json.loads(json.dumps(defaults)), key
    text = format_report(report)
    assert "options: threshold = 0.1, confidence = 0.99" in text
    assert all(
        len(line) <= 100
        for line in text.splitlines()
        if "options:" in line or line.startswith(" " * 15)
    )
