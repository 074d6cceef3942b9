"""Property-based fuzzing of ``mpm study``'s inputs: files and flags nobody wrote carefully.

Hypothesis writes random and mutated scenario and configuration files (random bytes,
wrong types, extreme numbers, ``nan``/``inf``, unknown keys, duplicated entries,
deleted keys) and random flag values, and runs the CLI in-process on them (a few
cases as real processes). Whatever the input, the outcome is one of two:

* exit 0 and a strict-JSON report (no ``NaN``/``inf``) that validates against the
  schema, or
* exit 2 and exactly one line on stderr naming the file (or the flag) at fault,

never a traceback, never exit 1, never a run past :data:`BOUND_S`. The examples are
derandomised (the same on every run, so CI time is stable); the base files are short
(0.1 h runs) so the inputs that pass validation run a whole study quickly.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import signal
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from monitor.cli.main import main
from monitor.report import validate_report

BOUND_S = 120
"""No single CLI run may take longer (a 0.1 h study takes a few seconds)."""

FUZZ = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

BASE_SCENARIO: dict[str, Any] = {
    "name": "fuzz",
    "description": "a short valid scenario the mutations start from",
    "duration_h": 0.1,
    "seed": 3,
    "noise": {"PSE": 0.0005, "LOAD": 0.0005, "SLEV": 0.05},
    "setpoint": [{"at_h": 0.02, "LOAD": 0.5}],
    "mismatch": [{"element": "g21", "gain": 1.5}],
    "disturbance": [{"cv": "LOAD", "kind": "step", "at_h": 0.05, "size": 0.005}],
}

BASE_CONFIG: dict[str, Any] = {
    "controller": {"prediction_horizon": 800, "control_horizon": 100, "block": 5},
    "analysis": {
        "detector": "sensitivity",
        "updater": "sqp",
        "detectors": {"sensitivity": {"confidence": 0.99}},
    },
}

CONFIG_KEYS = [
    ("controller", "prediction_horizon"),
    ("controller", "control_horizon"),
    ("controller", "block"),
    ("controller", "offset_gain"),
    ("controller", "qp_backend"),
    ("controller", "cv_soft_linear"),
    ("controller", "cv_constraint_steps"),
    ("controller", "cv_weights"),
    ("controller", "mv_targets"),
    ("analysis", "detector"),
    ("analysis", "updater"),
    ("analysis", "excitation"),
    ("analysis", "detectors"),
]
PLUGIN_OPTIONS = [
    ("detectors", "sensitivity", "confidence"),
    ("detectors", "sensitivity", "threshold"),
    ("detectors", "partial_correlation", "threshold"),
    ("detectors", "partial_correlation", "lags"),
    ("detectors", "cross_correlation", "ar_order"),
    ("updaters", "sqp", "holdout_fraction"),
    ("updaters", "closed_loop_id", "max_iter"),
    ("excitation_checks", "setpoint_energy", "min_ur_rms"),
    ("detectors", "nope", "x"),
]

EXTREME = st.sampled_from(
    [0, -1, 1, 1e300, -1e300, 1e-300, 1e9, 1e6, 1e4, 2**63 - 1, -(2**63), 0.5, 2.0]
)
WEIRD = st.one_of(
    EXTREME,
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.booleans(),
    st.lists(st.integers(min_value=-5, max_value=900), max_size=4),
    st.just({}),
    st.sampled_from(["g21", "g99", "LOAD", "step", "ramp", "random_walk", "daqp", "sqp"]),
)
KEY = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_019", min_size=1, max_size=10)


# -- a TOML writer for the generated documents ---------------------------------------


def _scalar(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # JSON string escapes are valid TOML basic strings
    if isinstance(value, list):
        return "[" + ", ".join(_scalar(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_scalar(v)}" for k, v in value.items()) + "}"
    raise TypeError(value)


def to_toml(doc: dict[str, Any], prefix: str = "") -> str:
    """TOML text of ``doc``: scalars first, then sub-tables and arrays of tables."""
    lines: list[str] = []
    tables: list[str] = []
    for key, value in doc.items():
        name = f"{prefix}.{json.dumps(key)}" if prefix else json.dumps(key)
        if isinstance(value, dict) and value and all(isinstance(v, dict) for v in value.values()):
            tables.append(f"[{name}]\n" + to_toml(value, name))
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            for item in value:
                tables.append(
                    f"[[{name}]]\n"
                    + "".join(f"{json.dumps(k)} = {_scalar(v)}\n" for k, v in item.items())
                )
        else:
            lines.append(f"{json.dumps(key)} = {_scalar(value)}\n")
    return "".join(lines) + "".join(tables)


# -- mutations ------------------------------------------------------------------------


@st.composite
def mutated_scenario(draw: st.DrawFn) -> str | bytes:
    """A scenario file: the base with one to three mutations, or random bytes."""
    if draw(st.integers(0, 9)) == 0:
        return draw(st.binary(max_size=200))
    doc = copy.deepcopy(BASE_SCENARIO)
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["set", "set_entry", "unknown", "duplicate", "delete"]))
        if kind == "set":
            doc[draw(st.sampled_from(["name", "duration_h", "seed", "description"]))] = draw(WEIRD)
        elif kind == "set_entry":
            table = draw(st.sampled_from(["noise", "setpoint", "mismatch", "disturbance"]))
            target = doc[table] if table == "noise" else doc[table][0]
            if not isinstance(target, dict):
                continue
            keys = [*sorted(target), "gain", "pole", "delay", "delay_add_h", "time_constant"]
            target[draw(st.sampled_from(keys))] = draw(WEIRD)
        elif kind == "unknown":
            doc[draw(KEY)] = draw(WEIRD)
        elif kind == "duplicate":
            table = draw(st.sampled_from(["setpoint", "mismatch", "disturbance"]))
            if isinstance(doc.get(table), list) and doc[table]:
                doc[table] = doc[table] * draw(st.integers(2, 50))
        else:
            doc.pop(draw(st.sampled_from(sorted(doc))), None)
    return to_toml(doc)


@st.composite
def mutated_config(draw: st.DrawFn) -> str | bytes:
    """A configuration file: the base with one or two mutations, or random bytes."""
    if draw(st.integers(0, 9)) == 0:
        return draw(st.binary(max_size=200))
    doc = copy.deepcopy(BASE_CONFIG)
    for _ in range(draw(st.integers(1, 2))):
        if draw(st.booleans()):
            table, key = draw(st.sampled_from(CONFIG_KEYS))
            doc[table][key] = draw(WEIRD)
        else:
            kind, plugin, option = draw(st.sampled_from(PLUGIN_OPTIONS))
            tables = doc["analysis"].setdefault("detectors", {})
            if not isinstance(tables, dict):
                continue
            target = tables if kind == "detectors" else doc["analysis"].setdefault(kind, {})
            target.setdefault(plugin, {})[option] = draw(WEIRD)
    return to_toml(doc)


FLAG_VALUE = st.one_of(
    st.text(max_size=10).filter(lambda s: not s.startswith("-")),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
    st.sampled_from(["nan", "inf", "-1", "0", "1e300", "sensitivity", "sqp", "x"]),
)


# -- running the CLI ---------------------------------------------------------------


@contextlib.contextmanager
def time_bound(seconds: int) -> Iterator[None]:
    """Raise ``TimeoutError`` in the test if the block runs past ``seconds``."""

    def expire(signum: int, frame: object) -> None:
        raise TimeoutError(f"mpm ran past {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def run_cli(args: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with time_bound(BOUND_S), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(args)
    return code, out.getvalue(), err.getvalue()


def _no_constants(name: str) -> Any:
    raise AssertionError(f"{name} in a report")


def assert_contract(code: int, out: str, err: str, *names: str) -> None:
    """Exit 0 with a valid strict-JSON report, or exit 2 with one line naming a culprit."""
    assert "Traceback" not in err and "Traceback" not in out, err
    if code == 0:
        report = json.loads(out, parse_constant=_no_constants)
        validate_report(report)
        return
    assert code == 2, (code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert any(name in lines[0] for name in names), (names, lines[0])


@pytest.fixture(scope="module")
def folder() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="mpm-fuzz-") as name:
        yield Path(name)


def _write(folder: Path, name: str, content: str | bytes) -> str:
    path = folder / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return str(path)


@FUZZ
@given(content=mutated_scenario())
def test_fuzzed_scenario_files(folder: Path, content: str | bytes) -> None:
    path = _write(folder, "scenario.toml", content)
    assert_contract(*run_cli(["study", path, "--json", "-q"]), path)


@FUZZ
@given(content=mutated_config())
def test_fuzzed_configuration_files(folder: Path, content: str | bytes) -> None:
    scenario = _write(folder, "base.toml", to_toml(BASE_SCENARIO))
    path = _write(folder, "mpm.toml", content)
    code, out, err = run_cli(["study", scenario, "--config", path, "--json", "-q"])
    assert_contract(code, out, err, path, scenario)


@settings(FUZZ, max_examples=15)  # most flag values are valid: each runs a study
@given(
    flag=st.sampled_from(["--seed", "--noise-scale", "--detector", "--updater", "--out"]),
    value=FLAG_VALUE,
)
def test_fuzzed_flag_values(folder: Path, flag: str, value: str) -> None:
    scenario = _write(folder, "base.toml", to_toml(BASE_SCENARIO))
    if flag == "--out":
        value = str(folder / value) if value and "\x00" not in value else str(folder)
    code, out, err = run_cli(["study", scenario, f"{flag}={value}", "--json", "-q"])
    if code == 0 and flag == "--out":
        assert Path(value).read_text() == out
    assert_contract(code, out, err, flag)


@settings(max_examples=3, deadline=None, derandomize=True, database=None)
@given(content=st.binary(min_size=1, max_size=120))
def test_random_bytes_in_a_real_process(folder: Path, content: bytes) -> None:
    path = _write(folder, "bytes.toml", content)
    proc = subprocess.run(
        [sys.executable, "-m", "monitor.cli", "study", path, "--json", "-q"],
        capture_output=True,
        text=True,
        check=False,
        timeout=BOUND_S,
    )
    assert_contract(proc.returncode, proc.stdout, proc.stderr, path)
