"""Models as readable markdown documents, and events as text-log entries.

A proposal document shows, per re-identified element, each parameter before and
after with its standard error and the relative change, the objective before and
after and the held-out fit; every document ends with the whole model (k, a, th per
element) so the reader sees what the controller would use.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import rerun as rr

from monitor.review.timing import At, at
from monitor.types import UpdateResult
from sim.model import ModelMatrix

__all__ = [
    "EVENT_KINDS",
    "log_document",
    "log_event",
    "model_markdown",
    "proposal_markdown",
]

EVENT_KINDS = {
    "detection": rr.TextLogLevel.WARN,
    "no_detection": rr.TextLogLevel.INFO,
    "insufficient_excitation": rr.TextLogLevel.WARN,
    "proposal": rr.TextLogLevel.WARN,
    "approval": rr.TextLogLevel.INFO,
    "rejection": rr.TextLogLevel.INFO,
    "redesign": rr.TextLogLevel.INFO,
    "error": rr.TextLogLevel.ERROR,
    "info": rr.TextLogLevel.INFO,
}
"""Event kinds and their default severity."""

_PARAMS = (("k", "k"), ("a", "a (1/h)"), ("th", "th (h)"))


def _pm(se: float | None) -> str:
    """`` ± 1.3e-06`` (two significant digits), or nothing without a standard error."""
    return "" if se is None else f" ± {se:.2g}"


def _g(value: float | None) -> str:
    return "-" if value is None else f"{value:.5g}"


def model_table(model: ModelMatrix) -> list[str]:
    """The 3x3 model as a markdown table: ``k/(s + a) exp(-th s)`` per element."""
    lines = [
        "| CV \\ MV | " + " | ".join(model.mv_names) + " |",
        "|---|" + "---|" * len(model.mv_names),
    ]
    for i, cv in enumerate(model.cv_names):
        cells = []
        for j in range(len(model.mv_names)):
            e = model[f"g{i + 1}{j + 1}"]
            cells.append(f"k={e.k:.4g} a={e.a:.3g} th={e.th:.3g}")
        lines.append(f"| **{cv}** | " + " | ".join(cells) + " |")
    return lines


def model_markdown(title: str, model: ModelMatrix, note: str = "") -> str:
    """A model in force (or approved, or applied) as a document."""
    lines = [f"# {title}", "", f"Model version {model.version}. {note}".rstrip(), ""]
    lines += model_table(model)
    return "\n".join(lines) + "\n"


def proposal_markdown(
    update: UpdateResult, model: ModelMatrix, *, status: str = "proposed", note: str = ""
) -> str:
    """An updater's proposal: parameters before and after with standard errors.

    Parameters
    ----------
    update : the updater's result (new parameters, standard errors, objective).
    model : the model the proposal would replace (for the full table after it).
    status : ``proposed``, ``approved``, ``rejected`` or ``applied``.
    """
    lines = [
        f"# Model update: {status.upper()}",
        "",
        f"Updater **{update.updater}**, replacing model version {model.version}. {note}".rstrip(),
        "",
        "| element | parameter | before | after ± std. error | change |",
        "|---|---|---|---|---|",
    ]
    for name, est in update.elements.items():
        after = {"k": est.k, "a": est.a, "th": est.th}
        for p, label in _PARAMS:
            before = est.before.get(p)
            held = " (held)" if p in est.held else ""
            change = (
                f"{100 * (after[p] - before) / before:+.1f}%" if before not in (None, 0.0) else "-"
            )
            lines.append(
                f"| {name} | {label}{held} | {_g(before)} "
                f"| **{_g(after[p])}**{_pm(est.se.get(p))} | {change} |"
            )
    lines += [
        "",
        f"Objective {update.objective_before:.4g} before, {update.objective_after:.4g} after.",
    ]
    lines += _validation_lines(update.validation)
    updated = model.with_elements(
        {n: type(model[n])(e.k, e.a, e.th) for n, e in update.elements.items()}
    )
    lines += ["", "## Model after the update", "", *model_table(updated)]
    return "\n".join(lines) + "\n"


def _validation_lines(val: Mapping[str, Any]) -> list[str]:
    """Held-out residual rms per CV before and after, when the updater reports it."""
    before, after = val.get("rms_before"), val.get("rms_after")
    if not isinstance(before, Mapping) or not isinstance(after, Mapping):
        return []
    frac = val.get("holdout_fraction")
    where = f"last {100 * frac:.0f}% of the window" if isinstance(frac, float) else "held out"
    parts = [f"{cv} {_g(before[cv])} -> {_g(after.get(cv))}" for cv in before if cv in after]
    return [f"Residual rms on held-out data ({where}): " + ", ".join(parts) + "."]


def log_document(rec: rr.RecordingStream, path: str, text: str, when: At) -> None:
    """A markdown document at ``path`` (static in a study, at a plant time in the daemon)."""
    with at(rec, when) as static:
        rec.log(path, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=static)


def log_event(
    rec: rr.RecordingStream,
    path: str,
    kind: str,
    text: str,
    when: At,
    level: str | None = None,
) -> None:
    """One text-log entry ``"<kind>: <text>"`` with the kind's severity (or ``level``)."""
    if kind not in EVENT_KINDS:
        raise ValueError(f"unknown event kind {kind!r}; expected one of {', '.join(EVENT_KINDS)}")
    severity = level or EVENT_KINDS[kind]
    with at(rec, when):
        # Events always sit on a timeline (a text log needs one to order its rows).
        rec.log(path, rr.TextLog(f"{kind}: {text}", level=severity))
