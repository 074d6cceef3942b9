"""The human summary of a study report, as ``mpm study`` prints it on a terminal.

Every figure carries its unit; an update shows the old (model) and, where the
scenario knows it, the true value beside the new one; CV bound excursions are
stated (noise-free, in the closed-loop run and in the step test).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sim.model import CV_UNITS, MV_UNITS

__all__ = ["study_summary"]

_PARAM_UNITS = {"k": "", "a": "1/h", "th": "h"}


def _fmt_h(value: float | None) -> str:
    return "not settled (> 9 h)" if value is None else f"{value:.2f} h"


def _bounds(label: str, figures: Mapping[str, Any]) -> str | None:
    parts = []
    if not figures.get("cv_within_bounds", True):
        over = {cv: v for cv, v in figures["cv_violation_max"].items() if v > 0}
        parts.append(
            "CV bounds exceeded: "
            + ", ".join(f"{cv} by {v:.3g} {CV_UNITS[cv]}" for cv, v in over.items())
        )
    if not figures.get("mv_within_bounds", True):
        parts.append("MV bounds NOT held")
    return f"{label}: " + "; ".join(parts) if parts else None


def _param(name: str, new: float, old: float | None, true: float | None) -> str:
    unit = _PARAM_UNITS[name]
    text = f"{name} {new:.4g}{' ' + unit if unit else ''}"
    extra = []
    if old is not None:
        extra.append(f"was {old:.4g}")
    if true is not None:
        extra.append(f"true {true:.4g}")
    return text + (f" ({', '.join(extra)})" if extra else "")


def study_summary(report: Mapping[str, Any]) -> str:
    """A few lines per run: settling, MV excursion, bounds, detection, update."""
    truth = report["truth"]
    lines = [
        f"scenario {report['scenario']} (seed {report['seed']}, noise scale "
        f"{report['noise_scale']:g}): truth {', '.join(truth['mismatched']) or 'no mismatch'}"
    ]
    for name, run in report["runs"].items():
        exc = ", ".join(f"{k} {v:.1f} {MV_UNITS[k]}" for k, v in run["mv_excursion"].items())
        lines.append(f"  {name:9s} LOAD settling {_fmt_h(run['load_settling_h'])}")
        lines.append(f"            MV excursion in the step test: {exc}")
        for label, key in (("closed loop", "closed_loop"), ("step test", "step_test")):
            text = _bounds(label, run.get(key, {}))
            if text:
                lines.append(f"            {text}")
        det = run["detection"]
        if "error" in det:
            lines.append(f"            detector {det['detector']} failed: {det['error']}")
        else:
            ok = "ok" if det["excitation"]["ok"] else "INSUFFICIENT"
            flagged = ", ".join(det["flagged"]) or "nothing"
            lines.append(f"            excitation {ok}; {det['detector']} flags {flagged}")
        upd = run.get("update")
        if upd:
            if upd.get("error"):
                lines.append(f"            update ({upd['updater']}) failed: {upd['error']}")
            for el, p in upd["elements"].items():
                before = p.get("before", {})
                true = truth.get("elements", {}).get(el, {})
                params = "; ".join(
                    _param(q, p[q], before.get(q), true.get(q)) for q in ("k", "a", "th")
                )
                lines.append(f"            update ({upd['updater']}) {el}: {params}")
    t = report["timing"]
    lines.append(f"  wall {t['wall_s']:.2f} s; MPC step median {t['mpc_step_ms_median']:.3f} ms")
    return "\n".join(lines)
