"""``mpm analyse``: one historian export through the monitor's analysis.

The export is read and checked (:mod:`monitor.historian.export`), put on the model
file's grid (:mod:`monitor.historian.grid`), and its longest stretch without gaps
becomes one window: the excitation check, detector and updater of the configuration
run on it as they do on a live window. The window is taken to start at rest at the
model file's operating point (the element states start at zero), as a study's run
does; an export should therefore begin in a steady period.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from monitor.analysis import Analysis, DetectionOutcome, UpdateOutcome
from monitor.errors import ConfigError
from monitor.historian.export import read_export
from monitor.historian.grid import Grid, longest_complete_run, resample
from monitor.window import Window
from sim.lti import ElementState
from sim.model_file import ModelFile

__all__ = ["SETPOINT_SUFFIX", "HistorianAnalysis", "analyse_export", "analysis_summary"]

SETPOINT_SUFFIX = "_SP"
"""A CV's set-point column is the CV's name with this suffix (optional)."""

MIN_SAMPLES = 36


@dataclass(frozen=True)
class HistorianAnalysis:
    """The report of one export (JSON-ready) and the window and outcomes behind it."""

    report: dict[str, Any]
    window: Window
    detection: DetectionOutcome
    update: UpdateOutcome | None


def _window(grid: Grid, model_file: ModelFile, start: int, stop: int) -> Window:
    model, op = model_file.model, model_file.operating_point
    assert op is not None
    col = {t: k for k, t in enumerate(grid.tags)}
    part = grid.values[start:stop]
    y = part[:, [col[c] for c in model.cv_names]]
    u = part[:, [col[m] for m in model.mv_names]]
    r = np.column_stack(
        [
            part[:, col[c + SETPOINT_SUFFIX]] if c + SETPOINT_SUFFIX in col else y[:, i]
            for i, c in enumerate(model.cv_names)
        ]
    )
    t_h = (grid.t_s[start:stop] - grid.t_s[start]) / 3600.0
    return Window(t_h, u, y, r, model, ElementState.zeros(model), op.u0, op.y0)


def analyse_export(
    path: str, model_file: ModelFile, analysis: Analysis, *, max_hold_s: float | None = None
) -> HistorianAnalysis:
    """Read, resample and analyse the export at ``path`` against ``model_file``."""
    if model_file.operating_point is None:
        raise ConfigError(
            "--model: a plain model JSON has no operating point; give a full model file"
        )
    model = model_file.model
    signals = (*model.cv_names, *model.mv_names)
    optional = tuple(c + SETPOINT_SUFFIX for c in model.cv_names)
    export = read_export(path, signals, optional)
    sample_s = model.sample_time_h * 3600.0
    grid = resample(export, sample_s, max_hold_s=max_hold_s)
    needed = [k for k, t in enumerate(grid.tags) if t in signals or t in optional]
    start, stop = longest_complete_run(grid, needed)
    if stop - start < MIN_SAMPLES:
        raise ConfigError(
            f"{path}: the longest stretch with every tag present is {stop - start} samples "
            f"of {sample_s:g} s; at least {MIN_SAMPLES} are needed"
        )
    window = _window(grid, model_file, start, stop)
    detection = analysis.detect(window)
    update = analysis.update(window, detection)
    held = grid.held[start:stop][:, needed]
    report: dict[str, Any] = {
        "file": path,
        "plant": model_file.plant,
        "model_version": model.version,
        "sample_time_s": sample_s,
        "ingest": {
            **export.counts,
            "grid_points": len(grid.t_s),
            "window": {
                "from_utc_s": float(grid.t_s[start]),
                "to_utc_s": float(grid.t_s[stop - 1]),
                "samples": stop - start,
            },
            "held_values": int(held.sum()),
            "setpoints": [t for t in optional if t in grid.tags],
        },
        "detection": detection.as_dict(),
        "update": update.as_dict() if update is not None else None,
    }
    return HistorianAnalysis(report, window, detection, update)


def analysis_summary(report: dict[str, Any]) -> str:
    """A few lines: what was read and dropped, the window, the verdict, the update."""
    ing = report["ingest"]
    win = ing["window"]
    lines = [
        f"{report['file']}: {ing['rows']} rows; dropped {ing['duplicates']} duplicate rows, "
        f"{ing['missing']} missing, {ing['bad']} bad and {ing['uncertain']} uncertain values",
        f"  window: {win['samples']} samples of {report['sample_time_s']:g} s "
        f"({win['samples'] * report['sample_time_s'] / 3600:.2f} h), "
        f"{ing['held_values']} values held from an earlier sample",
    ]
    det = report["detection"]
    if "error" in det:
        lines.append(f"  detector {det['detector']} failed: {det['error']}")
        return "\n".join(lines)
    exc = det.get("excitation", {})
    flagged = det.get("flagged", [])
    lines.append(
        f"  detector {det['detector']}: "
        + (f"mismatch in {', '.join(flagged)}" if flagged else "no mismatch found")
        + ("" if exc.get("ok", True) else " (excitation insufficient)")
    )
    update = report.get("update") or {}
    for name, est in update.get("elements", {}).items():
        lines.append(
            f"  proposed {name}: k {est['k']:.4g}, a {est['a']:.4g} 1/h, th {est['th']:.4g} h"
        )
    return "\n".join(lines)
