"""The replay seam: :class:`~monitor.plans.replay_hook.ReplayPlanner` in a replay's loop.

A replay-like driver (the controller loop stepped in plant time, the configured analysis
on each 5 h window) on ``no-excitation-g21``: the first window leaves everything
unsettled, the hook proposes and auto-approves a plan which the loop's controller runs;
the window over the plan names g21, and the hook's entry says so with the reported power.
"""

from __future__ import annotations

import json

import pytest

from monitor.analysis import build_analysis
from monitor.config import load_config
from monitor.plans.offline import detector_bounds, loop_window
from monitor.plans.replay_hook import ReplayPlanner
from sim.live import LiveLoop
from sim.scenario import load_scenario

pytestmark = pytest.mark.slow


def test_the_hook_plans_once_and_reports_what_the_plan_showed() -> None:
    config = load_config(None)
    analysis = build_analysis(config.analysis)
    loop = LiveLoop(load_scenario("no-excitation-g21"), config.controller)
    hook = ReplayPlanner(config, lambda w: detector_bounds(analysis.detect(w)))
    hook.attach(loop)
    n = round(config.monitor.window_h / loop.sample_time_h)
    entries = []
    for k in (1, 2, 3):
        while loop.n < k * n:
            loop.step()
        window = loop_window(loop, (k - 1) * n, k * n)
        entry = hook.after_analysis(loop, window, analysis.detect(window), k * n)
        entries.append(None if entry is None else dict(entry))
    assert entries[0] is not None and entries[0]["outcome"] == "admitted"
    assert entries[1] is None and entries[2] is None  # flagged, or nothing left to plan
    (plan,) = json.loads(json.dumps(hook.entries()))
    assert plan["outcome"] == "completed" and plan["flagged_after"] == ["g21"]
    assert plan["span_seq"] == [n, 2 * n]
    assert set(plan["reported_power"]) == set(plan["elements"]) and "g21" in plan["elements"]
