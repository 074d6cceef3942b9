"""A plan's predicted and actual trajectories in a real ``.rrd`` file, read back."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from monitor.review.plans import log_plan
from tests.plan_helpers import step_plan

PLANT_TIME = "plant_time"


def _scalars(store, entity: str) -> tuple[np.ndarray, np.ndarray]:
    tbl = store.reader(index=PLANT_TIME, contents=entity).to_arrow_table()
    t = np.array([v.total_seconds() / 3600 for v in tbl.column(PLANT_TIME).to_pylist()])
    rows = tbl.column(f"{entity}:Scalars:scalars").to_pylist()
    keep = [i for i, r in enumerate(rows) if r is not None]
    return t[keep], np.array([rows[i][0] for i in keep], float)


def test_predicted_and_actual_trajectories_and_the_summary_are_recorded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("RERUN", "on")
    rng = np.random.default_rng(7)
    t_pred = 5.0 + np.arange(0, 360) * 10 / 3600
    y_pred = np.column_stack([0.8 + 0 * t_pred, 0.45 - 0.03 * (t_pred < 5.5), 30 + 0 * t_pred])
    plan = replace(step_plan(), predicted_t_h=tuple(t_pred), predicted_y=tuple(map(tuple, y_pred)))
    y_act = y_pred + rng.normal(scale=1e-3, size=y_pred.shape)
    path = tmp_path / "plan.rrd"
    rec = rr.RecordingStream("mpm-test", recording_id="plan")
    rec.set_sinks(rr.FileSink(str(path)))
    log_plan(rec, "mill", plan, t_pred, y_act, "completed", {"g22": 0.97})
    rec.flush()
    rec.disconnect()
    store = RrdReader(path).stream().collect()
    base = f"/mill/plan/{plan.plan_id}"
    t, v = _scalars(store, f"{base}/predicted/LOAD")
    np.testing.assert_allclose(t, t_pred, atol=1e-9)
    np.testing.assert_allclose(v, y_pred[:, 1])
    t, v = _scalars(store, f"{base}/actual/LOAD")
    np.testing.assert_allclose(v, y_act[:, 1])
    doc = store.reader(index=None, contents=f"{base}/summary").to_arrow_table()
    text = doc.column(f"{base}/summary:TextDocument:text").to_pylist()[0][0]
    assert "outcome: **completed**" in text and "| g22 | 0.01 | 1.00 | 0.97 |" in text
