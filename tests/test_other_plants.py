"""Plants other than the mill: 2x2 and 4x4 model files with other sample times.

Each plant runs in closed loop under the MPC with the g21 gain of the plant 50% above
the model's, is exported as a historian CSV, and ``mpm analyse`` on its model file
must flag g21 and nothing else (the truth is the element the test changed). The
controller takes its weights from the model file (defaults sized to it): the packaged
``[controller]`` is the mill's three-by-three one.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from monitor.config import load_config
from sim.closed_loop import run_closed_loop, sample_times
from sim.model import Element
from sim.model_file import read_model_file
from sim.mpc import MPC, settings_for_model_file
from sim.plant import LinearPlant

T0 = 1_798_000_000.0


def model_doc(n: int, sample_s: float) -> dict[str, Any]:
    """An n x n plant in minutes: diagonal gains 1, off-diagonal 0.3, alternating signs."""

    def sig(name: str, centre: str) -> dict[str, Any]:
        return {"name": name, "unit": "%", centre: 50.0, "min": 0.0, "max": 100.0}

    return {
        "format": "mpm-model",
        "format_version": 1,
        "plant": f"p{n}{n}",
        "sample_time_s": sample_s,
        "time_unit": "min",
        "cvs": [sig(f"Y{i}", "y0") for i in range(n)],
        "mvs": [sig(f"U{j}", "u0") for j in range(n)],
        "elements": {
            f"g{i + 1}{j + 1}": {
                "gain": (1.0 if i == j else 0.3) * (-1) ** (i + j),
                "time_constant": 5.0 + 2 * i + j,
                "delay": 1.0 * (i != j),
            }
            for i in range(n)
            for j in range(n)
        },
    }


def closed_loop(
    model_path: Path, duration_h: float, rng: np.random.Generator
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The plant of ``model_path`` with g21 50% high under the MPC, one set-point step per
    CV spread over the run: the tag names (CVs, MVs, set-points), sample times (h) and
    rows (one column per tag)."""
    mf = read_model_file(model_path)
    model, op = mf.model, mf.operating_point
    assert op is not None
    n_cv = len(model.cv_names)
    settings = dataclasses.replace(
        settings_for_model_file(load_config(None).controller, mf),  # the file's weights
        prediction_horizon=200,
        control_horizon=40,
        constrained_steps=tuple(range(5, 201, 5)),
    )
    t_h = sample_times(duration_h, model.sample_time_h)
    g21 = model["g21"]
    plant = LinearPlant(
        model.with_elements({"g21": Element(1.5 * g21.k, g21.a, g21.th)}),
        op,
        rng.normal(size=(len(t_h), n_cv)) * 0.05,
        np.zeros((len(t_h), n_cv)),
    )
    r = np.tile(op.y0, (len(t_h), 1))
    for i in range(n_cv):  # one set-point step per CV, spread over the run
        r[len(t_h) * (i + 1) // (n_cv + 2) :, i] += 5.0
    traj = run_closed_loop(plant, MPC(model, settings, op), r, t_h)
    names = [*model.cv_names, *model.mv_names, *(f"{c}_SP" for c in model.cv_names)]
    return names, traj.t_h, np.column_stack([traj.y, traj.u, traj.r])


def export(path: Path, model_path: Path, duration_h: float, rng: np.random.Generator) -> None:
    names, t_h, rows = closed_loop(model_path, duration_h, rng)
    with path.open("w", newline="") as handle:
        w = csv.writer(handle)
        w.writerow(["timestamp", *names])
        for t, row in zip(T0 + t_h * 3600, rows, strict=True):
            w.writerow([repr(float(t)), *map(repr, map(float, row))])


@pytest.mark.parametrize(("n", "sample_s", "duration_h"), [(2, 60.0, 24.0), (4, 5.0, 6.0)])
def test_analyse_localises_g21_on_another_plant(
    tmp_path: Path, n: int, sample_s: float, duration_h: float
) -> None:
    model_path = tmp_path / "model.json"
    model_path.write_text(json.dumps(model_doc(n, sample_s)))
    export(tmp_path / "export.csv", model_path, duration_h, np.random.default_rng(100 + n))
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "monitor.cli",
            "analyse",
            str(tmp_path / "export.csv"),
            "--model",
            str(model_path),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["sample_time_s"] == sample_s
    assert len(report["detection"]["elements"]) == n * n
    assert report["detection"]["flagged"] == ["g21"]
    assert set(report["update"]["elements"]) == {"g21"}
