"""The distribution of ``mpm compare --random``: scenarios drawn at random, as TOML.

:data:`DISTRIBUTION` states it in words (the benchmark prints it before its table);
:func:`draw_scenario` draws one scenario's data from a seeded generator and
:func:`scenario_toml` writes it as a scenario file that ``mpm study`` runs.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

__all__ = ["DISTRIBUTION", "draw_scenario", "mismatch_kinds", "scenario_toml"]

CVS = ("PSE", "LOAD", "SLEV")
NOISE = {"PSE": 0.0005, "LOAD": 0.0005, "SLEV": 0.05}  # the bundled scenarios' noise
SETPOINT_MOVE = {"PSE": (0.01, 0.04), "LOAD": (0.02, 0.05), "SLEV": (2.0, 5.0)}
SETPOINT_RANGE = {"PSE": (0.70, 0.88), "LOAD": (0.35, 0.50), "SLEV": (10.0, 36.0)}
STEP = {"PSE": (0.002, 0.005), "LOAD": (0.002, 0.005), "SLEV": (0.5, 2.0)}
RAMP = {"PSE": (0.001, 0.005), "LOAD": (0.001, 0.005), "SLEV": (0.1, 0.5)}
WALK = {"PSE": (0.0005, 0.002), "LOAD": (0.0005, 0.002), "SLEV": (0.05, 0.2)}

DISTRIBUTION = f"""\
* 5 h runs, seed per draw; a third of the draws nominal (plant = model), the others
  1 (70%) or 2 (30%) mismatched elements anywhere in the 3x3 matrix, distinct;
* each mismatch one of: gain x f, pole x f (PSE row only: rows 2-3 are
  near-integrators), time constant x f (static gain kept; on rows 2-3 it acts as a
  gain), f = exp(+-U(ln 1.25, ln 2)) (x0.5-0.8 or x1.25-2); or a delay change of
  +-U(0.005, 0.03) h (2-11 samples; only + where the delay is under 0.03 h), equally
  likely;
* 1-3 CVs get a set-point move, each at U(0.5, 3) h, by +-U(range) from the nominal
  ({", ".join(f"{k} {a:g}-{b:g}" for k, (a, b) in SETPOINT_MOVE.items())}) clipped to
  ({", ".join(f"{k} {a:g}-{b:g}" for k, (a, b) in SETPOINT_RANGE.items())}), inside the
  CV limits;
* white measurement noise: the bundled levels (PSE, LOAD 0.0005, SLEV 0.05 m3) times
  U(0.5, 4);
* in half the draws, output disturbances on 1-2 random CVs, each a step (at U(0.5,
  4.5) h, +-{", ".join(f"{k} {a:g}-{b:g}" for k, (a, b) in STEP.items())}), a ramp
  (from U(0, 3) h, +-{", ".join(f"{k} {a:g}-{b:g}/h" for k, (a, b) in RAMP.items())})
  or a random walk ({", ".join(f"{k} {a:g}-{b:g}/sqrt(h)" for k, (a, b) in WALK.items())}),
  or the sum of two of them."""


def mismatch_kinds(element: str) -> tuple[str, ...]:
    """The parameter kinds a mismatch of ``element`` is drawn from (the scenario keys)."""
    return ("gain", "time_constant", "delay") + (("pole",) if element[1] == "1" else ())


def _signed(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi) * rng.choice([-1.0, 1.0]))


def draw_scenario(rng: np.random.Generator, index: int) -> dict[str, Any]:
    """One scenario from :data:`DISTRIBUTION`, as the data of a scenario file."""
    from sim.model import ELEMENT_NAMES, paper_model

    model = paper_model()
    data: dict[str, Any] = {
        "name": f"random-{index:04d}",
        "description": "drawn by mpm compare --random",
        "duration_h": 5.0,
        "seed": int(rng.integers(1, 2**31 - 1)),
    }
    scale = float(rng.uniform(0.5, 4.0))
    data["noise"] = {cv: round(v * scale, 8) for cv, v in NOISE.items()}
    moved = rng.choice(3, size=int(rng.integers(1, 4)), replace=False)
    setpoints = []
    for j in sorted(int(v) for v in moved):
        cv = CVS[j]
        y0 = {"PSE": 0.80, "LOAD": 0.45, "SLEV": 30.0}[cv]
        lo, hi = SETPOINT_RANGE[cv]
        value = float(np.clip(y0 + _signed(rng, *SETPOINT_MOVE[cv]), lo, hi))
        setpoints.append({"at_h": round(float(rng.uniform(0.5, 3.0)), 4), cv: round(value, 5)})
    data["setpoint"] = sorted(setpoints, key=lambda s: s["at_h"])
    if rng.random() >= 1 / 3:
        count = 1 if rng.random() < 0.7 else 2
        mismatches = []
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
            mismatches.append(entry)
        data["mismatch"] = mismatches
    if rng.random() < 0.5:
        disturbances = []
        for _ in range(int(rng.integers(1, 3))):
            cv = CVS[int(rng.integers(3))]
            kinds = rng.choice(["step", "ramp", "random_walk"], size=int(rng.integers(1, 3)))
            for kind in kinds:
                if kind == "step":
                    at, size = rng.uniform(0.5, 4.5), _signed(rng, *STEP[cv])
                elif kind == "ramp":
                    at, size = rng.uniform(0.0, 3.0), _signed(rng, *RAMP[cv])
                else:
                    at, size = 0.0, float(rng.uniform(*WALK[cv]))
                disturbances.append(
                    {"cv": cv, "kind": str(kind), "at_h": round(float(at), 4), "size": size}
                )
        data["disturbance"] = disturbances
    return data


def _value(v: Any) -> str:
    if isinstance(v, str):
        return json.dumps(v)
    return repr(float(v)) if isinstance(v, float) else str(int(v))


def scenario_toml(data: dict[str, Any]) -> str:
    """The scenario's TOML text (scalars, one table, arrays of tables: all it uses)."""
    lines = [f"{k} = {_value(v)}" for k, v in data.items() if not isinstance(v, dict | list)]
    for key, value in data.items():
        if isinstance(value, dict):
            lines += ["", f"[{key}]", *(f"{k} = {_value(v)}" for k, v in value.items())]
        elif isinstance(value, list):
            for item in value:
                lines += ["", f"[[{key}]]", *(f"{k} = {_value(v)}" for k, v in item.items())]
    return "\n".join(lines) + "\n"
