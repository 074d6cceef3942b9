"""A gain-g21 recording rendered headless with the default blueprint.

The native viewer runs without a window on a software Vulkan driver (CI installs
Debian's ``mesa-vulkan-drivers``; see ``.ci/run``). The same blueprint is rendered
once with the study's data and once over an empty recording; every plot of the
signal rows and of the 3x3 quality grid must differ from the empty render, i.e.
hold drawn data. Skips only where no Vulkan driver is installed, unless
``MPM_REQUIRE_SCREENSHOT=1`` (CI), where that is a failure.
"""

from __future__ import annotations

import glob
import os
import shutil

import numpy as np
import pytest
import rerun as rr
from PIL import Image

from monitor.review.blueprint import study_blueprint
from monitor.review.screenshot import render
from monitor.review.sinks import SinkOptions, open_recording
from monitor.review.study import record_study

ROW_SHARES = (3.0, 2.5, 2.2)  # monitor.review.blueprint.plant_layout


def _vulkan_available() -> bool:
    icds = glob.glob("/usr/share/vulkan/icd.d/*.json") + glob.glob("/etc/vulkan/icd.d/*.json")
    return bool(icds) and shutil.which("rerun") is not None


@pytest.fixture(scope="module")
def renders(study, tmp_path_factory):
    if not _vulkan_available():
        if os.environ.get("MPM_REQUIRE_SCREENSHOT") == "1":
            pytest.fail("no Vulkan driver or no rerun executable, and MPM_REQUIRE_SCREENSHOT=1")
        pytest.skip("no Vulkan driver (apt-get install mesa-vulkan-drivers)")
    out = tmp_path_factory.mktemp("shot")
    result = study("gain-g21")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RERUN", "on")
        rec, _ = record_study(result, SinkOptions(rrd=out / "g21.rrd"))
        rec.disconnect()
        empty, _ = open_recording(
            "mpm-study",
            "empty",
            SinkOptions(rrd=out / "empty.rrd"),
            study_blueprint(list(result.runs), 5.0, 10.0),
        )
        empty.log("placeholder", rr.TextDocument("nothing"), static=True)
        empty.flush()
        empty.disconnect()
    images = {}
    for name in ("g21", "empty"):
        render(out / f"{name}.rrd", out / f"{name}.png", window_size="1600x1500", time_h=5.0)
        images[name] = np.asarray(Image.open(out / f"{name}.png").convert("RGB"), dtype=np.int16)
    return images


def _cells(shape: tuple[int, ...]) -> dict[str, tuple[slice, slice]]:
    """Each plot's drawing area in the signal and quality grids, without the title bar
    and tick labels (approximate: from the blueprint's shares)."""
    h, w = shape[:2]
    top, bottom = 0.05 * h, 0.97 * h  # menu and tab bars; time panel
    edges = np.cumsum((0.0, *ROW_SHARES)) / sum(ROW_SHARES) * (bottom - top) + top
    cells = {}
    for section in range(2):
        y0, y1 = edges[section], edges[section + 1]
        for i in range(3):
            for j in range(3):
                cy0 = y0 + (y1 - y0) * (i + 0.2) / 3
                cy1 = y0 + (y1 - y0) * (i + 0.85) / 3
                cx0, cx1 = w * (j + 0.1) / 3, w * (j + 0.95) / 3
                key = f"{'signals' if section == 0 else 'quality'}[{i},{j}]"
                cells[key] = (slice(int(cy0), int(cy1)), slice(int(cx0), int(cx1)))
    return cells


def test_render_is_not_blank(renders):
    img = renders["g21"]
    assert img.shape[0] > 1000 and img.shape[1] > 1000
    grey = img.mean(axis=2)
    assert grey.std() > 10.0
    assert (grey > 200).mean() > 0.002  # text and lines


def test_every_plot_area_holds_drawn_data(renders):
    img, empty = renders["g21"], renders["empty"]
    assert img.shape == empty.shape
    # drawn: bright or coloured where the empty render is not (grid lines are dim grey)
    bright_or_coloured = (img.max(axis=2) > 110) | (np.ptp(img, axis=2) > 25)
    changed = (np.abs(img - empty).max(axis=2) > 30) & bright_or_coloured
    fractions = {k: float(changed[s].mean()) for k, s in _cells(img.shape).items()}
    bare = {k: f for k, f in fractions.items() if f < 0.002}
    assert not bare, f"plot areas without data: {bare}"
