"""Ingest, alignment, hygiene, state tracking and scheduling, without the bus."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from monitor.runtime.plant import LivePlant
from monitor.runtime.scheduler import ModelInForce, PlantSchedule, cut, gate_verdicts
from monitor.runtime.state import Anchor, propagate, switch_model
from monitor.runtime.streams import PlantStreams, signal_names
from monitor.window import Window
from monitor.wire.payload import encode_sample
from sim.lti import ElementState
from sim.model import CV_NAMES, MV_NAMES, SAMPLE_TIME_H, Element, paper_model
from sim.operating_point import PAPER_OPERATING_POINT as OP

T = SAMPLE_TIME_H
SIGNALS = signal_names(MV_NAMES, CV_NAMES)


def streams(capacity: int = 100) -> PlantStreams:
    s = PlantStreams(SIGNALS, capacity, T, reorder=3, max_ahead=20)
    s.start(0)
    return s


def test_alignment_out_of_order_and_seal() -> None:
    s = streams()
    for seq in (2, 0, 1):  # arrive out of order, all within the reorder horizon
        for sig in SIGNALS:
            assert s.offer(sig, seq, seq * T, 1.0 + seq) is None
    assert s.seal() == (0, 3)  # complete rows seal at once
    assert np.array_equal(s.rows(0, 3)[:, 0], [1.0, 2.0, 3.0])
    s.offer("mv/CFF", 3, 3 * T, 4.0)  # row 3 incomplete: not sealed yet
    assert s.seal() == (3, 3)
    for seq in range(4, 8):
        for sig in SIGNALS:
            s.offer(sig, seq, seq * T, 1.0)
    assert s.seal() == (3, 8)  # row 3 sealed by the horizon, with its gap
    row3 = s.rows(3, 4)[0]
    assert row3[0] == 4.0 and np.isnan(row3[1:]).all()


def test_every_drop_is_counted_by_reason() -> None:
    s = streams()
    for seq in range(10):
        for sig in SIGNALS:
            s.offer(sig, seq, seq * T, 1.0)
    s.seal()
    assert s.offer("mv/CFF", 9, 9 * T, 1.0) == "duplicate"
    assert s.offer("mv/CFF", 9, 9 * T, 2.0) == "conflict"  # same seq, another value
    assert s.offer("mv/XXX", 10, 10 * T, 2.0) == "unknown_key"
    assert s.offer("mv/CFF", 10, 3 * T, 2.0) == "out_of_order"
    assert s.offer("mv/CFF", 500, 500 * T, 2.0) == "future"
    s.offer("mv/CFF", 10, 10 * T, 2.0)
    s.offer("mv/CFF", 20, 20 * T, 2.0)
    s.seal()
    assert s.offer("cv/LOAD", 11, 11 * T, 2.0) == "late"
    before = s.rows(0, 10).copy()
    assert np.array_equal(before, s.rows(0, 10))
    counts = s.counters()
    assert {k: v for k, v in counts.items() if v} == {
        "duplicate": 1,
        "conflict": 1,
        "unknown_key": 1,
        "out_of_order": 1,
        "future": 1,
        "late": 1,
    }


def test_payload_errors_are_counted_and_never_reach_the_ring() -> None:
    from monitor.config import MonitorSettings

    plant = LivePlant("mill", MonitorSettings())
    plant.streams = streams()
    good = encode_sample(0, 0.0, 442.0)
    hostile = [
        b"",
        b"not json",
        b'{"schema": 1, "seq": "x", "t_h": 0, "value": 1}',
        b'{"schema": 2, "seq": 0, "t_h": 0.0, "value": 1.0}',
        b'{"schema": 1, "seq": 0, "t_h": 0.0, "value": NaN}',
        b'{"schema": 1, "seq": 0, "t_h": 0.0, "value": 1e999}',
        b'{"schema": 1, "seq": 0, "t_h": 0.0, "value": -5.0}',
        b"x" * 10_000_000,
    ]
    for payload in hostile:
        plant.ingest("mv/CFF", payload, None)
    plant.ingest("mv/CFF", good, None)
    plant.ingest("mv/CFF", good, None)
    counts = {k: v for k, v in plant.streams.counters().items() if v}
    assert counts == {
        "malformed": 3,
        "schema": 1,
        "non_finite": 2,
        "out_of_range": 1,
        "oversized": 1,
        "duplicate": 1,
    }
    assert plant.streams.accepted == 1
    assert plant.streams.rows(0, 1)[0, 0] == 442.0


def test_chunked_state_propagation_equals_one_shot() -> None:
    model = paper_model()
    rng = np.random.default_rng(7)
    du = np.cumsum(rng.normal(size=(900, 3)), axis=0)
    one = propagate(model, ElementState.zeros(model), du)
    state = ElementState.zeros(model)
    for a, b in ((0, 1), (1, 250), (250, 251), (251, 900)):
        state = propagate(model, state, du[a:b])
    np.testing.assert_allclose(state.outputs, one.outputs, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(state.past_inputs, one.past_inputs)
    # and equals the offline Window's state
    w = Window(
        t_h=np.arange(901) * T,
        u=np.vstack([du, du[-1:]]) + OP.u0,
        y=np.zeros((901, 3)),
        r=np.zeros((901, 3)),
        model=model,
        initial_state=ElementState.zeros(model),
        u0=OP.u0,
        y0=OP.y0,
    )
    np.testing.assert_allclose(w.state_at(900).outputs, one.outputs, rtol=1e-9, atol=1e-12)


def test_gain_only_model_switch_keeps_the_state_exact() -> None:
    model = paper_model()
    du = np.cumsum(np.random.default_rng(3).normal(size=(400, 3)), axis=0)
    new = model.with_element("g21", Element(model["g21"].k * 1.5, model["g21"].a))
    anchor = Anchor(100, propagate(model, ElementState.zeros(model), du[:100]), 0)
    switched = switch_model(anchor, model, new, warmup=2000)
    exact = propagate(new, ElementState.zeros(new), du[:100])
    np.testing.assert_allclose(switched.state.outputs, exact.outputs, rtol=1e-12)
    assert switched.trusted_from == 0
    pole = model.with_element("g11", Element(model["g11"].k, model["g11"].a * 2, 0.0111))
    assert switch_model(anchor, model, pole, warmup=2000).trusted_from == 2100


def test_schedule_waits_for_response_and_analyses_new_information(config: Any) -> None:
    settings = replace(config.monitor, check_interval_h=1 / 6, min_response_h=0.5)
    model = paper_model()
    sch = PlantSchedule(settings, T, 3)
    sch.set_model(ModelInForce(model, 0, OP.u0, OP.y0))
    sch.start(0)
    n = 1800
    rows = np.tile(np.concatenate([OP.u0, OP.y0, OP.y0]), (n, 1))
    rows[360:, 7] = 0.50  # LOAD set-point 0.45 -> 0.50 at 1 h
    s = PlantStreams(SIGNALS, sch.ring_rows + 400, T)
    s.start(0)
    s.write_rows(0, rows)
    s.seal()
    out = sch.feed(0, s.rows(0, n), s)
    analysed = [d.to_seq for d, w in out if d.analyse]
    assert analysed == [540, 900, 1260, 1620]  # 0.5 h after the move, then every max_interval
    reasons = {d.to_seq: d.reason for d, _ in out}
    assert reasons[360] == "no set-point move in the window"
    assert reasons[480] == "waiting for response after the move"
    assert reasons[600] == "no new information"
    d, w = next((d, w) for d, w in out if d.analyse)
    assert w is not None and cut(w, d).n_samples == 540


def test_gap_restarts_the_span_and_warmup(config: Any) -> None:
    settings = replace(config.monitor, warmup_h=1.0)
    model = paper_model()
    sch = PlantSchedule(settings, T, 3)
    sch.set_model(ModelInForce(model, 0, OP.u0, OP.y0))
    sch.start(0)
    rows = np.tile(np.concatenate([OP.u0, OP.y0, OP.y0]), (1200, 1))
    rows[100, 0] = np.nan  # an MV gap
    rows[300, 4] = np.nan  # a CV gap
    s = PlantStreams(SIGNALS, sch.ring_rows + 400, T)
    s.start(0)
    s.write_rows(0, rows)
    s.seal()
    sch.feed(0, s.rows(0, 1200), s)
    assert sch.anchor is not None and sch.anchor.trusted_from == 101 + 360
    assert sch.span_start(1200) == (461, "state warm-up")
    assert sch.gap_rows == 2 and sch.last_gap == 300


@pytest.mark.parametrize(
    "bound,expected", [(0.05, "ok"), (0.5, "inconclusive"), (None, "inconclusive")]
)
def test_ok_is_published_only_when_a_mismatch_was_seeable(bound: Any, expected: str) -> None:
    from monitor.types import DetectionResult, ElementVerdict, ExcitationResult

    elements = {
        n: ElementVerdict("ok", 0.01, bound, 0.1) for n in paper_model().as_dict()["elements"]
    }
    elements["g21"] = ElementVerdict("mismatch", 0.5, 0.02, 0.1)
    result = DetectionResult("x", ExcitationResult("c", {}), elements)
    gated = gate_verdicts(result)
    assert gated["g21"]["verdict"] == "mismatch"
    assert gated["g11"]["verdict"] == expected
