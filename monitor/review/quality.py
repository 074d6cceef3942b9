"""Model quality: every element's statistic as a 3x3 grid that reads like the model.

Per element ``gij`` (under ``<root>/quality/gij``):

* ``statistic``: the detector's statistic as bars: the correlation at each lag for the
  correlation detectors (Figs. 5-7 of the paper), or the single score of the
  sensitivity detector; red when the element is flagged;
* ``band/bound/{upper,lower}``: the detector's significance bound as a grey band (``±bound`` for a
  correlation, drawn under the bars);
* ``band/threshold/{upper,lower}``: the threshold (±0.4 for correlations) as an amber
  band.

A bar that leaves both bands is a detection. The same figures go to
``quality_trend/gij`` as a time series (score, bound, threshold), and the excitation
check per MV to ``excitation/<MV>``; ``analysis`` holds a markdown summary.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from monitor.analysis import DetectionOutcome
from monitor.review.layout import (
    BOUND_COLOR,
    FLAGGED_COLOR,
    OK_COLOR,
    THRESHOLD_COLOR,
    element_label,
)
from monitor.review.timing import At, at
from monitor.types import DetectionResult, ElementVerdict
from sim.model import ELEMENT_NAMES

__all__ = ["analysis_markdown", "log_detection", "log_quality_styles"]


def log_quality_styles(rec: rr.RecordingStream, root: str) -> None:
    """Static legend names of the trend series."""
    for el in ELEMENT_NAMES:
        rec.log(
            f"{root}/quality_trend/{el}",
            rr.SeriesLines(names=["score", "bound", "threshold"], widths=[2.0, 1.0, 1.0]),
            static=True,
        )


def _band(values: np.ndarray, abscissa: np.ndarray, color: tuple[int, ...]) -> rr.BarChart:
    return rr.BarChart(values, abscissa=abscissa, color=color, widths=np.ones(len(abscissa)))


def _element_bars(
    verdict: ElementVerdict,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, float | None]:
    """(abscissa, statistic, bound per abscissa, threshold) of one element."""
    if verdict.curve is not None and len(verdict.curve.lags):
        lags = np.asarray(verdict.curve.lags, float)
        vals = np.nan_to_num(np.asarray(verdict.curve.values, float))
        bound = np.nan_to_num(np.asarray(verdict.curve.bound, float))
        return lags, vals, bound, verdict.threshold
    x = np.zeros(1)
    score = np.array([verdict.score if verdict.score is not None else 0.0])
    bound_arr = None if verdict.bound is None else np.array([verdict.bound])
    return x, score, bound_arr, verdict.threshold


def log_detection(rec: rr.RecordingStream, root: str, outcome: DetectionOutcome, when: At) -> None:
    """The grid, the trends, excitation figures and the summary of one analysis."""
    with at(rec, when) as static:
        rec.log(
            f"{root}/analysis",
            rr.TextDocument(analysis_markdown(outcome), media_type=rr.MediaType.MARKDOWN),
            static=static,
        )
        result = outcome.result
        if result is None:
            return
        for el in ELEMENT_NAMES:
            v = result.elements[el]
            x, stat, bound, threshold = _element_bars(v)
            base = f"{root}/quality/{el}"
            color = FLAGGED_COLOR if v.verdict == "mismatch" else OK_COLOR
            signed = v.curve is not None
            widths = np.full(len(x), 0.8 if signed else 0.4)
            bars = rr.BarChart(stat, abscissa=x, color=color, widths=widths)
            rec.log(f"{base}/statistic", bars, static=static)
            if bound is not None:
                rec.log(f"{base}/band/bound/upper", _band(bound, x, BOUND_COLOR), static=static)
                if signed:
                    lower = _band(-bound, x, BOUND_COLOR)
                    rec.log(f"{base}/band/bound/lower", lower, static=static)
            if threshold is not None:
                th = np.full(len(x), float(threshold))
                upper = _band(th, x, THRESHOLD_COLOR)
                rec.log(f"{base}/band/threshold/upper", upper, static=static)
                if signed:
                    lower = _band(-th, x, THRESHOLD_COLOR)
                    rec.log(f"{base}/band/threshold/lower", lower, static=static)
            trend = [_nan(v.score), _nan(v.bound), _nan(v.threshold)]
            rec.log(f"{root}/quality_trend/{el}", rr.Scalars(trend), static=static)
        for mv, exc in result.excitation.per_mv.items():
            rms = exc.figures.get("ur_rms")
            rec.log(f"{root}/excitation/{mv}", rr.Scalars([_nan(rms)]), static=static)


def _nan(value: float | None) -> float:
    return float("nan") if value is None else float(value)


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.3g}"


def analysis_markdown(outcome: DetectionOutcome) -> str:
    """The analysis as markdown: flagged elements, excitation per MV, the 3x3 verdicts."""
    if outcome.result is None:
        return f"# Analysis\n\nDetector **{outcome.detector}** failed: {outcome.error}\n"
    res: DetectionResult = outcome.result
    flagged = ", ".join(res.flagged) or "nothing"
    lines = [
        f"# Analysis ({res.detector})",
        "",
        f"**Flagged: {flagged}**. Excitation check `{res.excitation.check}`: "
        + ("ok" if res.excitation.ok else "**insufficient**")
        + f". {res.score_meaning}",
        "",
        "| MV | excitation | rms u^r | explained | reason |",
        "|---|---|---|---|---|",
    ]
    for mv, exc in res.excitation.per_mv.items():
        f = exc.figures
        lines.append(
            f"| {mv} | {'ok' if exc.ok else 'FAIL'} | {_fmt(f.get('ur_rms'))} "
            f"| {_fmt(f.get('explained'))} | {exc.reason or '-'} |"
        )
    lines += ["", "| element | verdict | score | bound | threshold |", "|---|---|---|---|---|"]
    for el in ELEMENT_NAMES:
        v = res.elements[el]
        verdict = f"**{v.verdict}**" if v.verdict == "mismatch" else v.verdict
        lines.append(
            f"| {element_label(el)} | {verdict} | {_fmt(v.score)} | {_fmt(v.bound)} "
            f"| {_fmt(v.threshold)} |"
        )
    return "\n".join(lines) + "\n"
