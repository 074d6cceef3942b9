"""The routine days of ``mpm compare --random N --routine``, drawn at random, as TOML.

:data:`ROUTINE_DISTRIBUTION` states the distribution in words (printed before the
results); :func:`draw_routine_day` draws one scenario's data from a seeded generator,
written by :func:`monitor.random_draws.scenario_toml`. Mismatch kinds and sizes, noise
levels and disturbance sizes are those of the single-window benchmark
(:mod:`monitor.random_draws`); what differs is the length, the routine set-point moves
and the mismatch's onset.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from monitor.random_draws import (
    CVS,
    NOISE,
    RAMP,
    SETPOINT_MOVE,
    SETPOINT_RANGE,
    STEP,
    WALK,
    mismatch_kinds,
)

__all__ = ["ROUTINE_DISTRIBUTION", "draw_routine_day"]

Y0 = {"PSE": 0.80, "LOAD": 0.45, "SLEV": 30.0}

ROUTINE_DISTRIBUTION = f"""\
* days of U(24, 48) h, seed per draw; a third nominal (plant = model), the others 1
  (70%) or 2 (30%) mismatched elements anywhere in the 3x3 matrix, distinct, each
  appearing at U(0, 0.6) x the day's length (``[[mismatch]] at_h``);
* mismatch kinds and sizes as the single-window benchmark: gain, pole (PSE row only),
  time constant x f, f = exp(+-U(ln 1.25, ln 2)), or a delay change of +-U(0.005,
  0.03) h, equally likely;
* routine set-point moves: the first at U(1, 4) h, then every U(2, 8) h; each moves
  1 or 2 random CVs by +-U(range) from their current set-point
  ({", ".join(f"{k} {a:g}-{b:g}" for k, (a, b) in SETPOINT_MOVE.items())}) clipped to
  ({", ".join(f"{k} {a:g}-{b:g}" for k, (a, b) in SETPOINT_RANGE.items())});
* white measurement noise: the bundled levels times U(0.5, 4);
* in half the draws, output disturbances on 1-2 random CVs, each a step (at a uniform
  time, +-{", ".join(f"{k} {a:g}-{b:g}" for k, (a, b) in STEP.items())}), a ramp of
  U(1, 6) h then level (+-{", ".join(f"{k} {a:g}-{b:g}/h" for k, (a, b) in RAMP.items())})
  or a random walk ({", ".join(f"{k} {a:g}-{b:g}/sqrt(h)" for k, (a, b) in WALK.items())}),
  or the sum of two of them."""


def _signed(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi) * rng.choice([-1.0, 1.0]))


def _moves(rng: np.random.Generator, duration: float) -> list[dict[str, Any]]:
    current = dict(Y0)
    moves = []
    t = float(rng.uniform(1.0, 4.0))
    while t < duration - 0.5:
        entry: dict[str, Any] = {"at_h": round(t, 4)}
        for j in sorted(int(v) for v in rng.choice(3, size=int(rng.integers(1, 3)), replace=False)):
            cv = CVS[j]
            lo, hi = SETPOINT_RANGE[cv]
            current[cv] = round(
                float(np.clip(current[cv] + _signed(rng, *SETPOINT_MOVE[cv]), lo, hi)), 5
            )
            entry[cv] = current[cv]
        moves.append(entry)
        t += float(rng.uniform(2.0, 8.0))
    return moves


def _mismatches(rng: np.random.Generator, duration: float) -> list[dict[str, Any]]:
    from sim.model import ELEMENT_NAMES, paper_model

    model = paper_model()
    count = 1 if rng.random() < 0.7 else 2
    out = []
    for element in rng.choice(ELEMENT_NAMES, size=count, replace=False):
        name = str(element)
        kind = str(rng.choice(list(mismatch_kinds(name))))
        entry: dict[str, Any] = {"element": name}
        if kind == "delay":
            th = model[name].th
            add = _signed(rng, 0.005, 0.03) if th > 0.03 else float(rng.uniform(0.005, 0.03))
            entry["delay_add_h"] = round(add, 6)
        else:
            entry[kind] = round(float(np.exp(_signed(rng, np.log(1.25), np.log(2.0)))), 5)
        entry["at_h"] = round(float(rng.uniform(0.0, 0.6 * duration)), 4)
        out.append(entry)
    return out


def _disturbances(rng: np.random.Generator, duration: float) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for _ in range(int(rng.integers(1, 3))):
        cv = CVS[int(rng.integers(3))]
        for kind in rng.choice(["step", "ramp", "random_walk"], size=int(rng.integers(1, 3))):
            if kind == "step":
                at = round(float(rng.uniform(0.5, duration - 0.5)), 4)
                out.append({"cv": cv, "kind": "step", "at_h": at, "size": _signed(rng, *STEP[cv])})
            elif kind == "ramp":
                at = float(rng.uniform(0.0, duration - 1.0))
                end = min(at + float(rng.uniform(1.0, 6.0)), duration - 0.01)
                size = _signed(rng, *RAMP[cv])
                out.append({"cv": cv, "kind": "ramp", "at_h": round(at, 4), "size": size})
                out.append({"cv": cv, "kind": "ramp", "at_h": round(end, 4), "size": -size})
            else:
                out.append(
                    {
                        "cv": cv,
                        "kind": "random_walk",
                        "at_h": 0.0,
                        "size": float(rng.uniform(*WALK[cv])),
                    }
                )
    return out


def draw_routine_day(rng: np.random.Generator, index: int) -> dict[str, Any]:
    """One routine day from :data:`ROUTINE_DISTRIBUTION`, as the data of a scenario file."""
    duration = round(float(rng.uniform(24.0, 48.0)), 2)
    data: dict[str, Any] = {
        "name": f"routine-{index:04d}",
        "description": "drawn by mpm compare --random --routine",
        "duration_h": duration,
        "seed": int(rng.integers(1, 2**31 - 1)),
    }
    scale = float(rng.uniform(0.5, 4.0))
    data["noise"] = {cv: round(v * scale, 8) for cv, v in NOISE.items()}
    data["setpoint"] = _moves(rng, duration)
    if rng.random() >= 1 / 3:
        data["mismatch"] = _mismatches(rng, duration)
    if rng.random() < 0.5:
        data["disturbance"] = _disturbances(rng, duration)
    return data
