"""The study's Rerun recording, read back with Rerun's own reader (``rerun.chunk``).

One ``gain-g21`` study is recorded to a real ``.rrd`` file; the tests read entities,
timelines and values from the file, never from the objects that were logged.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from monitor.review.layout import ELEMENT_NAMES
from monitor.review.sinks import SinkOptions
from monitor.review.study import record_study

PLANT_TIME = "plant_time"


@pytest.fixture(scope="module")
def recording(study, tmp_path_factory):
    """(path, store, report) of a recorded gain-g21 study."""
    path = tmp_path_factory.mktemp("review") / "gain-g21.rrd"
    result = study("gain-g21")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RERUN", "on")  # conftest turns Rerun off for everything else
        rec, url = record_study(result, SinkOptions(rrd=path))
        rec.disconnect()
    assert url is None
    store = RrdReader(path).stream().collect()
    return path, store, result.report


def table(store, contents: str, index: str | None = PLANT_TIME) -> pa.Table:
    return store.reader(index=index, contents=contents).to_arrow_table()


def column(tbl: pa.Table, entity: str, component: str) -> list:
    return tbl.column(f"{entity}:{component}").to_pylist()


def scalars(store, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(plant time h, (N, K) values) of a Scalars entity, rows with data only."""
    tbl = table(store, entity)
    t = np.array([v.total_seconds() / 3600 for v in tbl.column(PLANT_TIME).to_pylist()])
    rows = column(tbl, entity, "Scalars:scalars")
    keep = [i for i, r in enumerate(rows) if r is not None]
    return t[keep], np.array([rows[i] for i in keep], float)


def bar_values(store, entity: str) -> np.ndarray:
    """The values of a static BarChart."""
    tbl = table(store, entity, index=None)
    cell = column(tbl, entity, "BarChart:values")[0][0]
    return np.asarray(cell["buffer"], float)


def text(store, entity: str, archetype: str = "TextDocument", index: str | None = None) -> list:
    tbl = table(store, entity, index=index)
    return [c[0] for c in column(tbl, entity, f"{archetype}:text") if c]


def test_recording_has_one_recording_and_the_default_blueprint(recording):
    path, store, report = recording
    reader = RrdReader(path)
    (rec,) = reader.recordings()
    assert rec.application_id == "mpm-study"
    assert rec.recording_id == f"gain-g21-seed{report['seed']}"
    assert len(reader.blueprints()) == 1
    assert PLANT_TIME in {c.name for c in store.schema().index_columns()}


def test_every_run_has_signals_quality_grid_documents_and_step(recording):
    _, store, report = recording
    entities = {f.entity_path for f in store.schema().component_columns()}
    for run in report["runs"]:
        root = f"/runs/{run}"
        expected = [f"{root}/cv/{cv}" for cv in ("PSE", "LOAD", "SLEV")]
        expected += [f"{root}/mv/{mv}" for mv in ("CFF", "MFS", "SFW")]
        expected += [f"{root}/residual", f"{root}/setpoint_driven", f"{root}/analysis"]
        expected += [f"{root}/quality/{el}/statistic" for el in ELEMENT_NAMES]
        expected += [f"{root}/documents/in_force", f"{root}/events", f"{root}/step/cv/LOAD"]
        missing = [e for e in expected if e not in entities]
        assert not missing, missing


def test_load_setpoint_steps_at_one_hour_in_percent(recording):
    _, store, _ = recording
    t, v = scalars(store, "/runs/mismatch/cv/LOAD")
    assert len(t) == 1800 and v.shape[1] == 4  # value, set-point, low, high bound
    sp = v[:, 1]
    assert np.allclose(sp[t < 1.0 - 1e-9], 45.0) and np.allclose(sp[t >= 1.0 - 1e-9], 50.0)
    first = t[np.argmax(sp > 47.5)]
    assert abs(first - 1.0) < 1e-6
    assert np.allclose(v[:, 2], 30.0) and np.allclose(v[:, 3], 50.0)
    # measured LOAD in % too: it follows the set-point to about 50
    assert 44.0 < v[0, 0] < 46.0 and 48.0 < np.median(v[t > 4.5, 0]) < 51.0


def test_g21_statistic_exceeds_bound_and_threshold_the_others_do_not(recording):
    _, store, report = recording
    det = report["runs"]["mismatch"]["detection"]
    for el in ELEMENT_NAMES:
        score, bound, threshold = (
            table(store, f"/runs/mismatch/quality_trend/{el}", index=None)
            .column(f"/runs/mismatch/quality_trend/{el}:Scalars:scalars")
            .to_pylist()[0]
        )
        bar = bar_values(store, f"/runs/mismatch/quality/{el}/statistic")
        assert np.max(np.abs(bar)) == pytest.approx(score, rel=1e-6)
        assert score == pytest.approx(det["elements"][el]["score"], rel=1e-9)
        flagged = score > bound and score > threshold
        assert flagged == (el == "g21"), (el, score, bound, threshold)


def test_proposal_document_holds_the_updated_k21_with_its_standard_error(recording):
    _, store, report = recording
    upd = report["runs"]["mismatch"]["update"]["elements"]["g21"]
    (doc,) = text(store, "/runs/mismatch/documents/proposal")
    assert "PROPOSED" in doc
    row = next(line for line in doc.splitlines() if line.startswith("| g21 | k |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    after, se = (float(c.strip().strip("*")) for c in cells[3].split("±"))
    before = float(cells[2])
    assert before == pytest.approx(upd["before"]["k"], rel=1e-4)
    assert after == pytest.approx(upd["k"], rel=1e-4)
    assert se == pytest.approx(upd["se"]["k"], rel=0.05)  # two significant digits
    (applied,) = text(store, "/runs/updated/documents/proposal")
    assert "APPLIED" in applied


def events(path: Path, entity: str) -> list[tuple[float, str, str]]:
    """Every (plant time h, level, text) row of a text log, read chunk by chunk.

    (A dataframe query keeps one row per time; two events can share a time.)
    """
    rows = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity:
            d = chunk.to_record_batch().to_pydict()
            for t, level, txt in zip(
                d[PLANT_TIME], d["TextLog:level"], d["TextLog:text"], strict=True
            ):
                rows.append((t.total_seconds() / 3600, level[0], txt[0]))
    return sorted(rows)


def test_events_are_text_logs_with_severity_at_the_window_end(recording):
    path, _, _ = recording
    rows = events(path, "/runs/mismatch/events")
    texts = [r[2] for r in rows]
    assert any(re.match(r"detection: sensitivity flags g21 \(score", t) for t in texts), texts
    assert any(t.startswith("proposal: sqp proposes g21: k 0.000715 -> ") for t in texts), texts
    assert {r[1] for r in rows} == {"WARN"}
    assert all(4.99 < r[0] < 5.0 for r in rows)
    (redesign,) = events(path, "/runs/updated/events")[:1]
    assert redesign[0] == 0.0 and redesign[2].startswith("redesign: controller redesigned")


def test_step_responses_before_and_after_the_update(recording):
    _, store, report = recording

    def settling(run: str) -> float:
        t, v = scalars(store, f"/runs/{run}/step/cv/LOAD")
        outside = np.flatnonzero(np.abs(v[:, 0] - 50.0) > 0.1)  # 0.001 as a fraction
        return float(t[outside[-1] + 1] - 1.0)

    for run in ("mismatch", "updated"):
        assert settling(run) == pytest.approx(report["runs"][run]["load_settling_h"], abs=0.01)
    assert settling("mismatch") > 5 * settling("updated")


def test_cli_study_writes_the_recording(tmp_path, monkeypatch):
    from monitor.cli.main import main

    monkeypatch.setenv("RERUN", "on")
    rrd, out = tmp_path / "s.rrd", tmp_path / "r.json"
    assert main(["study", "no-excitation", "--rrd", str(rrd), "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    ((_, level, event),) = events(rrd, "/runs/mismatch/events")
    assert event.startswith("insufficient_excitation") and level == "WARN"
    assert "update" not in report["runs"]["mismatch"]


def test_cli_rejects_a_recording_in_a_missing_directory(tmp_path, capsys):
    from monitor.cli.main import main

    bad = tmp_path / "nope" / "s.rrd"
    assert main(["study", "gain-g21", "--rrd", str(bad)]) == 2
    assert f"{bad}: directory" in capsys.readouterr().err


def test_spawn_without_a_display_is_a_clear_error(monkeypatch):
    from monitor.errors import MpmError
    from monitor.review.sinks import open_recording

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(MpmError, match="no display"):
        open_recording("t", "t", SinkOptions(mode="spawn"), None)


def _listening(port: int) -> set[str]:
    """Local addresses listening on TCP ``port`` (from /proc/net/tcp and tcp6)."""
    found = set()
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(name) as f:
            for line in f.readlines()[1:]:
                local, state = line.split()[1], line.split()[3]
                addr, hexport = local.split(":")
                if state == "0A" and int(hexport, 16) == port:
                    found.add(addr)
    return found


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc/net/tcp")
def test_serve_listens_on_loopback_only(monkeypatch):
    from monitor.review.screenshot import free_port
    from monitor.review.sinks import open_recording

    monkeypatch.setenv("RERUN", "on")
    port = free_port()
    rec, url = open_recording("t", "serve", SinkOptions(mode="serve", port=port), None)
    try:
        # rerun-sdk 0.47 renamed the path /proxy to /relay (and still accepts /proxy).
        assert url in {f"rerun+http://127.0.0.1:{port}/{path}" for path in ("proxy", "relay")}
        addrs = wait_for_listening(port)
        assert addrs == {"0100007F"}, addrs  # 127.0.0.1, nothing on 0.0.0.0 or other IPs
    finally:
        rec.disconnect()


def wait_for_listening(port: int, timeout: float = 10.0) -> set[str]:
    import time

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        found = _listening(port)
        if found:
            return found
        time.sleep(0.02)
    raise AssertionError(f"nothing listens on port {port} after {timeout} s")


def test_compare_recording_has_every_detector_grid_on_the_same_window(tmp_path, monkeypatch):
    from monitor.cli.main import main

    monkeypatch.setenv("RERUN", "on")
    rrd = tmp_path / "c.rrd"
    args = ["compare", "--scenarios", "gain-g21", "--seeds", "101", "--rrd", str(rrd)]
    assert main([*args, "--detectors", "sensitivity,partial_correlation"]) == 0
    store = RrdReader(rrd).stream().collect()
    root = "/compare/gain-g21/seed101"
    for run in ("nominal", "mismatch"):
        t, v = scalars(store, f"{root}/{run}/cv/LOAD")
        assert len(t) == 1800 and np.allclose(v[t >= 1.0 - 1e-9, 1], 50.0)
    curve = bar_values(store, f"{root}/mismatch/partial_correlation/quality/g21/statistic")
    bound = bar_values(store, f"{root}/mismatch/partial_correlation/quality/g21/band/bound/upper")
    assert len(curve) == len(bound) == 60  # causal lags 1-60
    assert np.max(np.abs(curve)) > 0.4 and np.any(np.abs(curve) > bound)
    nominal = bar_values(store, f"{root}/nominal/partial_correlation/quality/g21/statistic")
    nominal_bound = bar_values(
        store, f"{root}/nominal/partial_correlation/quality/g21/band/bound/upper"
    )
    assert not np.any((np.abs(nominal) > 0.4) & (np.abs(nominal) > nominal_bound))
    score = bar_values(store, f"{root}/mismatch/sensitivity/quality/g21/statistic")
    assert score.shape == (1,) and score[0] > 0.1
