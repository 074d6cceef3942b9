"""The default layout, read top to bottom: plant signals, the 3x3 model-quality grid,
then events, the analysis summary, model documents and step responses.

:func:`plant_layout` lays out one plant root; :func:`plant_blueprint` is the daemon's
(one tab per plant), :func:`study_blueprint` the study's (one tab per run, the
mismatch run first, its step responses next to the updated model's).
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb
from rerun.blueprint.encodings import TextLogColumn, TextLogColumnKind

from monitor.review.layout import CV_NAMES, ELEMENT_NAMES, MV_NAMES, cv_unit, element_label, mv_unit

__all__ = [
    "plant_blueprint",
    "plant_layout",
    "plant_signals_grid",
    "quality_grid",
    "study_blueprint",
]

RECENT_H = 6.0
"""Plant hours the daemon's signal plots show, up to the time cursor."""
STEP_LOAD_RANGE = (44.0, 51.0)
"""LOAD axis of the step plots (%): the 45 -> 50 step and its overshoot."""


def _time_axis(x_range_h: tuple[float, float] | str | None) -> rrb.TimeAxis | None:
    """A fixed plant-time range (h), ``"recent"`` (the last hours up to the cursor),
    ``"all"`` (the whole timeline) or None (the viewer's default)."""
    if x_range_h is None:
        return None
    if x_range_h == "recent":
        start = rrb.TimeRangeBoundary.cursor_relative(seconds=-3600.0 * RECENT_H)
        end = rrb.TimeRangeBoundary.cursor_relative(seconds=0.05 * 3600.0 * RECENT_H)
    elif x_range_h == "all":
        start = end = rrb.TimeRangeBoundary.infinite()
    else:
        assert not isinstance(x_range_h, str)
        start, end = (rrb.TimeRangeBoundary.absolute(seconds=3600.0 * h) for h in x_range_h)
    return rrb.TimeAxis(view_range=rrb.TimeRange(start=start, end=end), zoom_lock=False)


def _events(path: str) -> rrb.View:
    """A text log of events: time, severity and text (the entity path is implied)."""
    return rrb.TextLogView(
        origin=path,
        name="events",
        columns=rrb.TextLogColumns(
            text_log_columns=[
                TextLogColumn(TextLogColumnKind.LogLevel),
                TextLogColumn(TextLogColumnKind.Body),
            ]
        ),
    )


def _series(
    path: str,
    name: str,
    axis: rrb.TimeAxis | None,
    legend: bool = False,
    y_range: tuple[float, float] | None = None,
) -> rrb.View:
    return rrb.TimeSeriesView(
        origin=path,
        name=name,
        axis_x=axis,
        axis_y=None if y_range is None else rrb.ScalarAxis(range=y_range),
        plot_legend=rrb.PlotLegend(visible=legend),
    )


def plant_signals_grid(
    root: str,
    *,
    x_range_h: tuple[float, float] | str | None = None,
    third: str | None = None,
) -> rrb.Container:
    """CVs, MVs, residuals and ``u^r`` of a root; the ninth cell is the analysis
    summary, or the text log at ``third`` when given."""
    axis = _time_axis(x_range_h)
    last: rrb.View = (
        rrb.TextDocumentView(origin=f"{root}/analysis", name="analysis")
        if third is None
        else _events(third)
    )
    return rrb.Grid(
        *[
            _series(
                f"{root}/cv/{cv}", f"{cv} ({cv_unit(cv)}), set-point, bounds", axis, cv == "PSE"
            )
            for cv in CV_NAMES
        ],
        *[_series(f"{root}/mv/{mv}", f"{mv} ({mv_unit(mv)}), bounds", axis) for mv in MV_NAMES],
        _series(f"{root}/residual", "residuals y - yhat", axis, True),
        _series(f"{root}/setpoint_driven", "set-point-driven MV components u^r", axis, True),
        last,
        grid_columns=3,
        name="plant signals",
    )


def quality_grid(root: str, title: str = "") -> rrb.Container:
    """The 3x3 statistic grid of ``<root>/quality`` (row = CV, column = MV)."""
    prefix = f"{title} " if title else ""
    return rrb.Grid(
        *[
            rrb.BarChartView(
                origin=f"{root}/quality/{el}",
                name=f"{el} {title}" if title else element_label(el),
                plot_legend=rrb.PlotLegend(visible=False),
            )
            for el in ELEMENT_NAMES
        ],
        grid_columns=3,
        name=f"{prefix}model quality (bars: statistic; grey: significance bound; amber: threshold)",
    )


def plant_layout(
    root: str,
    name: str,
    *,
    x_range_h: tuple[float, float] | str | None = None,
    steps: Sequence[tuple[str, str]] = (),
    step_range_h: tuple[float, float] | str | None = None,
) -> rrb.Container:
    """One plant (or one run): signals, quality grid, events and documents.

    Parameters
    ----------
    root : the plant's entity root (``plants/<id>`` or ``runs/<run>``).
    name : the tab's title.
    x_range_h : plant-time range of the signal plots: (start, end) in h, ``"recent"``
        (the last hours up to the cursor, for a live plant) or ``"all"``.
    steps : (title, root) of the step tests to show side by side in the last row.
    step_range_h : plant-time range of the step plots (h).
    """
    signals = plant_signals_grid(root, x_range_h=x_range_h)
    quality = quality_grid(root)
    step_axis = _time_axis(step_range_h)
    bottom = rrb.Horizontal(
        _events(f"{root}/events"),
        rrb.TextDocumentView(origin=f"{root}/documents/proposal", name="proposal"),
        rrb.TextDocumentView(origin=f"{root}/documents/in_force", name="model in force"),
        *[
            _series(
                f"{step_root}/step/cv/LOAD",
                f"LOAD step (%), {title}",
                step_axis,
                True,
                STEP_LOAD_RANGE,
            )
            for title, step_root in steps
        ],
        column_shares=[4, 3, 2] + [2] * len(steps),
        name="events and models",
    )
    return rrb.Vertical(signals, quality, bottom, row_shares=[3, 2.5, 2.2], name=name)


def plant_blueprint(plant_ids: Sequence[str]) -> rrb.Blueprint:
    """The daemon's default blueprint: one tab per plant."""
    from monitor.review.layout import plant_root

    tabs = [
        plant_layout(
            plant_root(p),
            p,
            x_range_h="recent",
            steps=(
                ("original model", f"{plant_root(p)}/before"),
                ("proposed model", f"{plant_root(p)}/after"),
            ),
            step_range_h="all",
        )
        for p in plant_ids
    ]
    top: rrb.Container = tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs)
    return rrb.Blueprint(top, rrb.TimePanel(state="collapsed"), collapse_panels=True)


def study_blueprint(
    runs: Sequence[str], duration_h: float, step_duration_h: float
) -> rrb.Blueprint:
    """The study's default blueprint: the mismatch run first, then the others.

    The mismatch run's last row shows the LOAD step with the original model next to
    the one with the updated model (when there is one).
    """
    from monitor.review.layout import run_root

    order = [r for r in ("mismatch", "nominal", "updated") if r in runs]
    order += [r for r in runs if r not in order]
    tabs = []
    for run in order:
        steps = [(f"{run} run's model", run_root(run))]
        if run == "mismatch" and "updated" in runs:
            steps = [
                ("original model", run_root("mismatch")),
                ("updated model", run_root("updated")),
            ]
        tabs.append(
            plant_layout(
                run_root(run),
                f"{run} run",
                x_range_h=(0.0, duration_h),
                steps=steps,
                step_range_h=(0.0, step_duration_h),
            )
        )
    top: rrb.Container = tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs, active_tab=0)
    return rrb.Blueprint(top, collapse_panels=True)
