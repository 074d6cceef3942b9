"""Rival explanations: one registered generator each, judged by one rule.

The example rival of the engine's documentation page (docs/pages/detection-engine.md)
is run from the page itself: registered, it must make a chosen element ambiguous
where its explanation fits as well, and appear in the row's scored rivals; removed,
the element is a plain mismatch again.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from monitor.config import Config
from monitor.study import run_streams, simulate_run
from monitor.window import Window
from plugins.row_regression import Block, select_row
from plugins.row_rivals import RIVALS
from plugins.sensitivity import SensitivityDetector
from sim.model import paper_model
from sim.operating_point import PAPER_OPERATING_POINT as OP
from sim.scenario import load_scenario

PAGE = Path(__file__).resolve().parents[1] / "docs" / "pages" / "detection-engine.md"
NOISE = 5e-4


@pytest.fixture(scope="module")
def window(config: Config) -> Window:
    model = paper_model()
    traj = simulate_run(load_scenario("nominal"), model, model, config, run_streams(11)[0])
    return Window.from_trajectory(traj, model, OP)


def _example_code() -> str:
    section = PAGE.read_text().split("## Adding a rival", 1)[1]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match is not None, "the page's example generator"
    return match.group(1)


def test_the_documented_rival_is_one_short_generator() -> None:
    code = _example_code()
    assert len(code.strip().splitlines()) <= 15


def test_a_registered_rival_is_judged_by_the_one_rule(window: Window) -> None:
    """An element whose gain column is a level shift (with pole and delay columns, so
    that it is charged as many parameters as a fitted step), on a residual that is one:
    with the built-in step rivals off, the drift rivals cannot explain a step and the
    element is a plain mismatch; the documented level-shift rival explains it as well."""
    detector = SensitivityDetector.from_config({"step_rivals": 0})
    n = window.n_samples
    since = np.arange(n) - n // 3
    shift = np.where(since >= 0, 1.0, 0.0)
    columns = np.column_stack([shift, shift * np.exp(-np.maximum(since, 0) / 60.0), since == 0])
    blocks = [Block("g21", ("k", "a", "th"), (1.0, 1.0, 1.0), 0.02 * columns)]  # e: +50%
    e = 0.01 * shift + np.random.default_rng(5).normal(size=n) * NOISE
    plain = select_row(e, blocks, detector.options)
    assert plain.selected == ["g21"] and not plain.ambiguous
    assert "a drift instead" in {r["rival"] for r in plain.rivals}
    before = list(RIVALS)
    try:
        exec(compile(_example_code(), str(PAGE), "exec"), {})
        assert len(RIVALS) == len(before) + 1
        row = select_row(e, blocks, detector.options)
    finally:
        RIVALS[:] = before
    assert row.selected == ["g21"]
    assert row.ambiguous == {"g21": ["a level shift instead"]}
    scored = [r for r in row.rivals if r["rival"] == "a level shift instead"]
    assert len(scored) == 1 and scored[0]["ambiguous"] is True
    assert not select_row(e, blocks, detector.options).ambiguous


def test_a_switched_off_rival_is_not_scored(window: Window) -> None:
    detector = SensitivityDetector.from_config({"step_rivals": 0})
    blocks = detector.row_blocks(window, 1, {0, 1})
    g21 = next(b for b in blocks if b.element == "g21")
    e = 0.5 * g21.X[:, 0] + np.random.default_rng(6).normal(size=window.n_samples) * NOISE
    row = select_row(e - e[0], blocks, detector.options)
    labels = {r["rival"] for r in row.rivals}
    assert "a step disturbance instead" not in labels and "a drift instead" in labels
