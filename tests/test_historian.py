"""Historian exports: reading, quality, duplicates, the grid, and ``mpm analyse``.

The must-show: a 24 h simulated ``gain-g21`` run exported clean, and again with 2% of
the values missing, 1% of bad quality (their cells hold a wrong number the reader
must not use), timestamps jittered by up to 40% of a sample and a duplicated block,
gives the same flagged elements as the clean export; the truth is the scenario's
mismatched elements, not the detector's.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from monitor.config import load_config
from monitor.errors import ConfigError
from monitor.historian.export import read_export
from monitor.historian.grid import longest_complete_run, resample
from monitor.study import simulate_run
from sim.model import paper_model
from sim.model_file import builtin_model_path
from sim.scenario import load_scenario

T0 = 1_798_000_000.0  # an epoch second on a 10 s boundary
TAGS = ["PSE", "LOAD", "SLEV", "CFF", "MFS", "SFW"]
SPS = ["PSE_SP", "LOAD_SP", "SLEV_SP"]


def mpm(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "monitor.cli", *args], capture_output=True, text=True, timeout=300
    )


def write_csv(path: Path, header: list[str], rows: list[list[str]]) -> Path:
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows(rows)
    return path


@pytest.fixture(scope="module")
def run() -> tuple[np.ndarray, np.ndarray, list[str]]:
    """24 h of gain-g21 (times in s, values of TAGS + SPS) and the true mismatch."""
    scenario = dataclasses.replace(load_scenario("gain-g21"), duration_h=24.0)
    model = paper_model()
    traj = simulate_run(
        scenario, scenario.plant_model(model), model, load_config(None), np.random.default_rng(7)
    )
    values = np.column_stack([traj.y, traj.u, traj.r])
    return T0 + traj.t_h * 3600.0, values, scenario.mismatched_elements


def corrupted_rows(
    t: np.ndarray, values: np.ndarray, rng: np.random.Generator
) -> tuple[list[str], list[list[str]], dict[str, int]]:
    """The export with missing cells, bad-quality cells, jitter and a duplicate block."""
    n, k = values.shape
    jittered = t + rng.uniform(-4.0, 4.0, size=n)  # below half a sample (5 s)
    missing = rng.random((n, k)) < 0.02
    bad = (rng.random((n, k)) < 0.01) & ~missing
    header = ["timestamp"]
    for name in TAGS + SPS:
        header += [name, f"{name}.quality"]
    rows = []
    for i in range(n):
        stamp = np.datetime_as_string(np.datetime64(int(jittered[i] * 1e6), "us"), unit="us")
        row = [stamp + "Z"]
        for j in range(k):
            cell = (
                "" if missing[i, j] else repr(float(values[i, j] * (100.0 if bad[i, j] else 1.0)))
            )
            row += [cell, "BadSensorFailure" if bad[i, j] else "Good"]
        rows.append(row)
    block = rows[3000:3120]
    rows = rows[:3120] + block + rows[3120:]
    return (
        header,
        rows,
        {"duplicates": len(block), "missing": int(missing.sum()), "bad": int(bad.sum())},
    )


def test_corrupted_export_finds_the_same_mismatch_as_the_clean_one(
    tmp_path: Path, run: tuple[np.ndarray, np.ndarray, list[str]]
) -> None:
    t, values, truth = run
    clean = write_csv(
        tmp_path / "clean.csv",
        ["timestamp", *TAGS, *SPS],
        [[f"{ti:.3f}", *map(repr, map(float, v))] for ti, v in zip(t, values, strict=True)],
    )
    header, rows, made = corrupted_rows(t, values, np.random.default_rng(2026))
    dirty = write_csv(tmp_path / "dirty.csv", header, rows)
    model = str(builtin_model_path())
    reports = {}
    for name, path in (("clean", clean), ("dirty", dirty)):
        out = mpm("analyse", str(path), "--model", model, "--json")
        assert out.returncode == 0, out.stderr
        reports[name] = json.loads(out.stdout)
    assert reports["clean"]["detection"]["flagged"] == truth
    assert reports["dirty"]["detection"]["flagged"] == reports["clean"]["detection"]["flagged"]
    ingest = reports["dirty"]["ingest"]
    assert {k: ingest[k] for k in made} == made
    assert set(reports["dirty"]["update"]["elements"]) == set(
        reports["clean"]["update"]["elements"]
    )


def test_bad_quality_is_dropped_and_the_last_good_value_held(tmp_path: Path) -> None:
    rows = [
        [f"{T0 + 10 * n + (3 if n % 2 else -3):.1f}", str(float(n)), "Good" if n != 2 else "Bad"]
        for n in range(6)
    ]
    path = write_csv(tmp_path / "e.csv", ["timestamp", "A", "A.quality"], rows)
    export = read_export(path, ["A"])
    assert export.counts["bad"] == 1
    grid = resample(export, 10.0)
    np.testing.assert_array_equal(grid.t_s, T0 + 10.0 * np.arange(6))
    np.testing.assert_array_equal(grid.values[:, 0], [0.0, 1.0, 1.0, 3.0, 4.0, 5.0])
    np.testing.assert_array_equal(grid.held[:, 0], [False, False, True, False, False, False])


def test_a_value_older_than_the_hold_is_a_gap(tmp_path: Path) -> None:
    times = [0, 10, 20, 80, 90, 100, 110]
    path = write_csv(tmp_path / "g.csv", ["timestamp", "A"], [[str(T0 + s), "1.5"] for s in times])
    grid = resample(read_export(path, ["A"]), 10.0, max_hold_s=30.0)
    # 30..50 s hold the 20 s value (age <= 30 s); 60 and 70 s are a gap.
    assert np.isnan(grid.values[6:8, 0]).all() and not np.isnan(grid.values[:6, 0]).any()
    start, stop = longest_complete_run(grid, [0])
    np.testing.assert_array_equal(grid.t_s[start:stop], T0 + 10.0 * np.arange(6))


def test_status_codes_and_words_set_the_quality(tmp_path: Path) -> None:
    quality = ["0", "0x40000000", "0x80000000", "UncertainLastUsableValue", "good", ""]
    rows = [[str(T0 + 10 * n), "2.0", q] for n, q in enumerate(quality)]
    export = read_export(
        write_csv(tmp_path / "q.csv", ["timestamp", "A", "A.quality"], rows), ["A"]
    )
    assert (export.counts["uncertain"], export.counts["bad"]) == (2, 1)
    np.testing.assert_array_equal(np.isnan(export.values[:, 0]), [0, 1, 1, 1, 0, 0])


MALFORMED = [
    (["timestamp", "A"], [["1", "2"]], "row 1, column B"),
    (["timestamp", "A", "B", "C"], [["1", "2", "3", "4"]], "row 1, column C"),
    (["timestamp", "A", "B"], [["1", "2", "3"], ["2", "x7", "3"]], "row 3, column A"),
    (
        ["timestamp", "A", "B"],
        [["1", "2", "3"], ["yesterday", "2", "3"]],
        "row 3, column timestamp",
    ),
    (
        ["timestamp", "A", "B"],
        [["10", "2", "3"], ["20", "2", "3"], ["15", "2", "3"]],
        "row 4, column timestamp",
    ),
    (["timestamp", "A", "B"], [["10", "2", "3"], ["10", "2", "4"]], "row 3, column timestamp"),
    (["timestamp", "A", "B"], [["10", "2", "3"], ["20", "2"]], "row 3, column B"),
]


@pytest.mark.parametrize(("header", "rows", "where"), MALFORMED)
def test_a_malformed_export_names_file_row_and_column(
    tmp_path: Path, header: list[str], rows: list[list[str]], where: str
) -> None:
    path = write_csv(tmp_path / "bad.csv", header, rows)
    with pytest.raises(ConfigError) as err:
        read_export(path, ["A", "B"])
    assert str(err.value).startswith(f"{path}: {where}:") and "\n" not in str(err.value)


def test_analyse_cli_malformed_file_is_one_line_exit_2(tmp_path: Path) -> None:
    header = ["timestamp", *TAGS]
    rows = [[str(T0 + 10 * n), *["1.0"] * 6] for n in range(40)]
    rows[17][2] = "n/a"
    path = write_csv(tmp_path / "bad.csv", header, rows)
    out = mpm("analyse", str(path), "--model", str(builtin_model_path()))
    assert out.returncode == 2
    assert out.stderr == f"mpm: error: {path}: row 19, column LOAD: 'n/a' is not a number\n"


def test_parquet_export_reads_like_the_csv(tmp_path: Path) -> None:
    pa = pytest.importorskip("pyarrow")
    pq = pytest.importorskip("pyarrow.parquet")
    t = T0 + 10.0 * np.arange(5)
    a = np.array([1.0, 2.0, np.nan, 4.0, 5.0])
    table = pa.table({"timestamp": t, "A": a, "A.quality": ["Good", "Good", "Good", "Bad", "Good"]})
    pq.write_table(table, tmp_path / "e.parquet")
    rows = [
        [repr(float(ti)), "" if np.isnan(v) else repr(float(v)), q]
        for ti, v, q in zip(t, a, ["Good", "Good", "Good", "Bad", "Good"], strict=True)
    ]
    csv_path = write_csv(tmp_path / "e.csv", ["timestamp", "A", "A.quality"], rows)
    from_parquet, from_csv = (
        read_export(tmp_path / "e.parquet", ["A"]),
        read_export(csv_path, ["A"]),
    )
    np.testing.assert_array_equal(from_parquet.values, from_csv.values)
    np.testing.assert_array_equal(from_parquet.t_s, from_csv.t_s)
    assert from_parquet.counts == from_csv.counts == {**from_csv.counts, "missing": 1, "bad": 1}


def test_analyse_rrd_records_the_window_and_the_verdict(
    tmp_path: Path, run: tuple[np.ndarray, np.ndarray, list[str]], monkeypatch: pytest.MonkeyPatch
) -> None:
    from rerun.chunk import RrdReader

    monkeypatch.setenv("RERUN", "on")  # conftest turns Rerun off for everything else
    t, values, truth = run
    n = 2160  # the first 6 h
    path = write_csv(
        tmp_path / "six-hours.csv",
        ["timestamp", *TAGS, *SPS],
        [[f"{ti:.3f}", *map(repr, map(float, v))] for ti, v in zip(t[:n], values[:n], strict=True)],
    )
    out = mpm(
        "analyse", str(path), "--model", str(builtin_model_path()), "--rrd", str(tmp_path / "a.rrd")
    )
    assert out.returncode == 0, out.stderr
    (rrd,) = tmp_path.glob("a.*.rrd")
    texts, cv_rows = [], 0
    for chunk in RrdReader(rrd).stream():
        if chunk.entity_path == "/plants/mill/events":
            texts += [x[0] for x in chunk.to_record_batch().to_pydict()["TextLog:text"]]
        if chunk.entity_path == "/plants/mill/cv/LOAD":
            cv_rows += chunk.num_rows
    assert cv_rows >= n  # every sample of the window (and the series style row)
    assert len(texts) == 1 and all(f"flags {e}" in texts[0] for e in truth)
