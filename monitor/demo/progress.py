"""What ``mpm demo`` tells the person watching: progress lines on stderr.

:class:`Progress` turns the children's JSON lines (the simulator's and the monitor's
events) into one readable line each; :func:`say` writes a line.
"""

from __future__ import annotations

import sys
from typing import Any

__all__ = ["Progress", "say"]


def say(text: str) -> None:
    """One progress line of the demo on stderr."""
    sys.stderr.write(f"demo: {text}\n")
    sys.stderr.flush()


def _fmt_params(elements: dict[str, Any]) -> str:
    out = []
    for n, e in elements.items():
        se = e.get("se") or {}
        before = e.get("before") or {}
        out.append(
            ", ".join(
                f"{n}.{p} {before.get(p, float('nan')):.4g} -> {e[p]:.4g}"
                + (f" (se {se[p]:.2g})" if se.get(p) is not None else "")
                for p in ("k", "a", "th")
            )
        )
    return "; ".join(out)


class Progress:
    """Turns the children's JSON lines into readable progress lines on stderr."""

    def __init__(self, T: float) -> None:
        self.T = T
        self.last_skip: str | None = None

    def sim(self, item: dict[str, Any]) -> None:
        ev = item.get("event")
        if ev == "ready":
            say(f"sim: plant {item['plant']} ({item['scenario']}) ready, model v1")
        elif ev == "holding":
            say(f"sim: holding at {item['t_h']:.2f} h until a redesign is applied")
        elif ev == "applied":
            say(f"sim: controller redesigned, model v{item['version']} ({item['reason']})")
        elif ev == "refused":
            say(f"sim: approved model refused: {item['reason']}")
        elif ev == "resumed":
            say("sim: running again on the redesigned controller")
        elif ev == "done":
            say(f"sim: done after {item['samples']} samples")

    def monitor(self, item: dict[str, Any]) -> None:
        ev = item.get("event")
        if ev == "skip" and item["reason"] != self.last_skip:
            self.last_skip = item["reason"]
            say(f"monitor: excitation check at {item['to_seq'] * self.T:.2f} h: {item['reason']}")
        elif ev == "verdict":
            w = item["window"]
            exc = "excited" if item.get("excitation_ok") else "not excited enough"
            flagged = ", ".join(item["flagged"]) or "nothing"
            say(
                f"monitor: analysis of {w['from_t_h']:.2f}-{w['to_t_h']:.2f} h on model "
                f"v{item['model_version']}: {exc}; {item['detector']} flags {flagged}"
            )
        elif ev == "proposal" and item.get("created"):
            say(f"monitor: proposal {item['id']}: {_fmt_params(item['elements'])}")
        elif ev == "approved":
            say(f"monitor: proposal {item['proposal_id']} approved (--auto-approve)")
        elif ev == "model" and item["version"] > 1:
            t = item["active_from_seq"] * self.T
            say(f"monitor: following model v{item['version']} from {t:.2f} h")
