"""A set-point missing from the stream is held, not a gap: the window keeps its move.

A set-point holds between moves, so a row whose only missing values are set-points
takes the last one seen; a move hidden in such a gap is dated at the first row after
it. A missing MV or CV is still a gap (the span restarts after it). Before this rule a
single set-point sample lost after the run's last move cut the move out of every later
window, and the analysis due after it never came.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from monitor.runtime.scheduler import ModelInForce, PlantSchedule, cut, held_setpoints
from monitor.runtime.streams import PlantStreams, signal_names
from sim.model import CV_NAMES, MV_NAMES, SAMPLE_TIME_H, paper_model
from sim.operating_point import PAPER_OPERATING_POINT as OP

T = SAMPLE_TIME_H
SIGNALS = signal_names(MV_NAMES, CV_NAMES)
LOAD_SP = SIGNALS.index("sp/LOAD")


def schedule(config: Any, rows: np.ndarray) -> tuple[PlantSchedule, list[Any]]:
    settings = replace(config.monitor, check_interval_h=1 / 6, min_response_h=0.5)
    sch = PlantSchedule(settings, T, 3)
    sch.set_model(ModelInForce(paper_model(), 0, OP.u0, OP.y0))
    sch.start(0)
    s = PlantStreams(SIGNALS, sch.ring_rows + 400, T)
    s.start(0)
    s.write_rows(0, rows)
    s.seal()
    return sch, sch.feed(0, s.rows(0, rows.shape[0]), s)


def test_a_setpoint_gap_keeps_the_move_in_the_window_and_dates_a_hidden_move_after_it(
    config: Any,
) -> None:
    n = 1500
    rows = np.tile(np.concatenate([OP.u0, OP.y0, OP.y0]), (n, 1))
    rows[360:, LOAD_SP] = 0.50  # a move at 1 h
    rows[1000:, LOAD_SP] = 0.45  # and one at 1000, hidden in the gap 998..1002
    rows[400:405, LOAD_SP] = np.nan  # lost after the first move
    rows[998:1003, LOAD_SP] = np.nan
    sch, out = schedule(config, rows)
    analysed = {d.to_seq: (d, w) for d, w in out if d.analyse}
    # 0.5 h after the move at 360 (the gap at 400 does not cut it off), every
    # max_interval after, then 0.5 h after the hidden move, dated at 1003 (1183 -> 1200)
    assert sorted(analysed) == [540, 900, 1200], sorted(analysed)
    assert all(d.from_seq == 0 for d, _ in analysed.values())
    assert [d.last_move_seq for d, _ in analysed.values()] == [360, 360, 1003]
    assert sch.gap_rows == 0 and sch.setpoint_rows == 10
    d, w = analysed[540]
    assert w is not None
    r = cut(w, d).r
    assert not np.isnan(r).any()
    assert np.all(r[400:405, LOAD_SP - 6] == 0.50), "held at the last value seen"


def test_a_cv_gap_is_still_a_gap(config: Any) -> None:
    rows = np.tile(np.concatenate([OP.u0, OP.y0, OP.y0]), (700, 1))
    rows[360:, LOAD_SP] = 0.50
    rows[400, SIGNALS.index("cv/LOAD")] = np.nan
    sch, out = schedule(config, rows)
    assert not any(d.analyse for d, _ in out)
    assert sch.gap_rows == 1 and sch.span_start(700) == (401, "gap")


def test_held_setpoints_fills_forward_and_leading_values_back() -> None:
    r = np.array([[np.nan, np.nan], [1.0, np.nan], [np.nan, np.nan], [2.0, np.nan]])
    got = held_setpoints(r)
    assert np.array_equal(got[:, 0], [1.0, 1.0, 1.0, 2.0])
    assert np.isnan(got[:, 1]).all(), "a set-point never seen stays missing"


def put_row(s: PlantStreams, seq: int, value: float = 1.0) -> list[str | None]:
    return [s.offer(sig, seq, seq * T, value) for sig in SIGNALS]


def test_a_stream_resuming_past_an_outage_longer_than_max_ahead_restarts_the_grid(
    config: Any,
) -> None:
    """Rows 0..9, silence, then rows from 100 (beyond max_ahead = 20): the first
    ``reorder`` rows after the outage are dropped as future, then the grid restarts and
    the schedule takes the rows between as one MV gap (the state restarts after it)."""
    s = PlantStreams(SIGNALS, 200, T, reorder=3, max_ahead=20)
    s.start(0)
    sch = PlantSchedule(config.monitor, T, 3)
    sch.set_model(ModelInForce(paper_model(), 0, OP.u0, OP.y0))
    sch.start(0)
    for seq in range(10):
        put_row(s, seq)
    a, b = s.seal()
    sch.feed(a, s.rows(a, b), s)
    for seq in range(100, 103):
        assert set(put_row(s, seq)) == {"future"}
    assert set(put_row(s, 103)) == {None} and s.resumes == 1
    for seq in range(104, 110):
        put_row(s, seq)
    a, b = s.seal()
    assert a == 103 and b == 110
    sch.feed(a, s.rows(a, b), s)
    assert sch.gap_rows == 103 - 10 and sch.last_gap == 102
    assert sch.anchor is not None and sch.anchor.seq == 103
    assert sch.anchor.trusted_from > 103, "the state is a guess after the outage"
    assert s.counters()["future"] == 3 * len(SIGNALS)


def test_a_stray_seq_far_ahead_of_a_live_stream_is_dropped_and_the_stream_goes_on() -> None:
    s = PlantStreams(SIGNALS, 200, T, reorder=3, max_ahead=20)
    s.start(0)
    for seq in range(30):
        put_row(s, seq)
        if seq % 2 == 0:  # a bogus seq, far ahead, on every other row
            assert s.offer("mv/CFF", 1000 + seq, (1000 + seq) * T, 1.0) == "future"
    assert s.resumes == 0 and s.head == 29
