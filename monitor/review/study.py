"""A whole ``mpm study`` as one recording: each run under ``runs/<run>``.

Each run (nominal, mismatch, updated) gets its plant signals, residuals and ``u^r``
over its window on the ``plant_time`` timeline (every run starts at 0 h), its
analysis (static: one per run), its detection, proposal and redesign events at the
end of its window, its model documents and its LOAD step test.
"""

from __future__ import annotations

import rerun as rr

from monitor.analysis import DetectionOutcome
from monitor.review.blueprint import study_blueprint
from monitor.review.documents import log_document, log_event, model_markdown, proposal_markdown
from monitor.review.layout import run_root
from monitor.review.quality import log_detection, log_quality_styles
from monitor.review.signals import (
    log_plant_samples,
    log_residuals,
    log_setpoint_driven,
    log_signal_styles,
    time_columns,
)
from monitor.review.sinks import SinkOptions, open_recording
from monitor.review.steps import log_step_test
from monitor.review.timing import STATIC, At
from monitor.study import RunRecord, StudyResult
from sim.operating_point import PAPER_OPERATING_POINT, OperatingPoint

__all__ = ["detection_event", "log_run", "log_study", "record_study"]


def detection_event(outcome: DetectionOutcome) -> tuple[str, str]:
    """(kind, text) of the event a detection outcome gives."""
    if outcome.result is None:
        return "error", f"detector {outcome.detector} failed: {outcome.error}"
    res = outcome.result
    if not res.excitation.ok:
        failed = [mv for mv, e in res.excitation.per_mv.items() if not e.ok]
        return "insufficient_excitation", f"{', '.join(failed)} not excited enough; " + (
            f"{res.detector} flags {', '.join(res.flagged) or 'nothing'}"
        )
    if res.flagged:
        scores = ", ".join(
            f"{n} (score {res.elements[n].score:.3g} > bound {res.elements[n].bound:.3g})"
            if res.elements[n].score is not None and res.elements[n].bound is not None
            else n
            for n in res.flagged
        )
        return "detection", f"{res.detector} flags {scores}"
    return "no_detection", f"{res.detector} flags nothing"


def log_run(
    rec: rr.RecordingStream, record: RunRecord, op: OperatingPoint = PAPER_OPERATING_POINT
) -> None:
    """One run's signals, analysis, detection event, model in force and step test."""
    from plugins.setpoint_driven import project_on_setpoints

    root = run_root(record.name)
    traj, window = record.trajectory, record.window
    log_signal_styles(rec, root)
    log_quality_styles(rec, root)
    indexes = time_columns(traj.t_h)
    log_plant_samples(rec, root, indexes, traj.y, traj.u, traj.r, op)
    log_residuals(rec, root, indexes, window.residuals)
    log_setpoint_driven(rec, root, indexes, project_on_setpoints(window).ur)
    log_detection(rec, root, record.detection, STATIC)
    end = At(t_h=float(traj.t_h[-1]))
    kind, text = detection_event(record.detection)
    log_event(rec, f"{root}/events", kind, text, end)
    title = {
        "nominal": "Model in force (plant = model)",
        "mismatch": "Model in force (original model, plant changed)",
        "updated": "Model in force (updated model applied)",
    }.get(record.name, "Model in force")
    log_document(
        rec, f"{root}/documents/in_force", model_markdown(title, record.controller_model), STATIC
    )
    log_step_test(rec, root, record.step, op)


def log_study(
    rec: rr.RecordingStream, result: StudyResult, op: OperatingPoint = PAPER_OPERATING_POINT
) -> None:
    """Every run of ``result``, the proposal on the mismatch run and its application."""
    for record in result.runs.values():
        log_run(rec, record, op)
    mismatch = result.runs.get("mismatch")
    update = result.update
    if mismatch is None or update is None:
        return
    root = run_root("mismatch")
    end = At(t_h=float(mismatch.trajectory.t_h[-1]))
    if update.result is None:
        log_event(
            rec, f"{root}/events", "error", f"updater {update.updater} failed: {update.error}", end
        )
        return
    upd = update.result
    changes = ", ".join(
        f"{n}: k {e.before.get('k', float('nan')):.4g} -> {e.k:.4g} "
        f"(se {e.se.get('k') or float('nan'):.2g})"
        for n, e in upd.elements.items()
    )
    log_event(rec, f"{root}/events", "proposal", f"{upd.updater} proposes {changes}", end)
    log_document(
        rec,
        f"{root}/documents/proposal",
        proposal_markdown(upd, mismatch.controller_model, status="proposed"),
        STATIC,
    )
    updated = result.runs.get("updated")
    if updated is not None:
        uroot = run_root("updated")
        log_event(
            rec,
            f"{uroot}/events",
            "redesign",
            f"controller redesigned with model version {updated.controller_model.version}",
            At(t_h=0.0),
        )
        log_document(
            rec,
            f"{uroot}/documents/proposal",
            proposal_markdown(upd, mismatch.controller_model, status="applied"),
            STATIC,
        )


def record_study(
    result: StudyResult,
    options: SinkOptions,
    *,
    op: OperatingPoint = PAPER_OPERATING_POINT,
) -> tuple[rr.RecordingStream, str | None]:
    """Open the sinks, log the study with its default blueprint, flush.

    Returns the stream (keep it alive while serving) and the live URL, if any.
    """
    report = result.report
    first = next(iter(result.runs.values()))
    duration_h = float(first.trajectory.t_h[-1] + first.window.sample_time_h)
    step_h = float(first.step.t_h[-1] + first.window.sample_time_h)
    blueprint = study_blueprint(list(result.runs), duration_h, step_h)
    rec, url = open_recording(
        "mpm-study", f"{report['scenario']}-seed{report['seed']}", options, blueprint
    )
    log_study(rec, result, op)
    rec.flush(timeout_sec=30.0)
    return rec, url
