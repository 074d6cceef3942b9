"""Payload schema version 1: round trips, and every reason a payload is refused."""

from __future__ import annotations

import json
import math

import msgspec
import pytest

from monitor.wire import payload as pl
from sim.model import ELEMENT_NAMES, paper_model
from sim.model_messages import (
    approved_from_matrix,
    approved_matrix,
    message_matrix,
    message_operating_point,
    model_message_from_matrix,
)
from sim.operating_point import PAPER_OPERATING_POINT


def _raw(**fields: object) -> bytes:
    base: dict[str, object] = {"schema": 1, "seq": 7, "t_h": 7 * 10 / 3600, "value": 0.45}
    base.update(fields)
    return json.dumps(base).encode()


def _reason(fn: object, payload: bytes, *args: object) -> str:
    with pytest.raises(pl.PayloadError) as info:
        fn(payload, *args)  # type: ignore[operator]
    assert info.value.reason in pl.REASONS
    return info.value.reason


def test_sample_round_trip_is_exact() -> None:
    for seq, value in ((0, 0.45), (123456789, 442.00000000000006), (5, 1e-300)):
        t_h = seq * (10.0 / 3600.0)
        got = pl.decode_sample(pl.encode_sample(seq, t_h, value))
        assert (got.schema, got.seq, got.t_h, got.value) == (1, seq, t_h, value)
    assert len(pl.encode_sample(10**9, 1e5, 442.123456789)) < pl.MAX_SAMPLE_BYTES


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"", "malformed"),
        (b"not json", "malformed"),
        (b"[1, 2]", "malformed"),
        (_raw(value="0.45"), "malformed"),
        (_raw(seq=True), "malformed"),
        (_raw(seq=7.0), "malformed"),
        (_raw(extra=1), "malformed"),
        (json.dumps({"schema": 1, "seq": 7, "t_h": 0.0}).encode(), "malformed"),
        (_raw(schema=2), "schema"),
        (json.dumps({"schema": 0, "other": "layout"}).encode(), "schema"),
        (_raw(value=math.nan), "non_finite"),
        (_raw(value=math.inf), "non_finite"),
        (_raw(t_h=-math.inf), "non_finite"),
        (_raw(value=1.0).replace(b"1.0", b"1e999"), "non_finite"),
        (_raw(t_h=-0.1), "out_of_range"),
        (_raw(t_h=2e6), "out_of_range"),
        (_raw(seq=-1), "out_of_range"),
        (_raw(seq=2**60), "out_of_range"),
        (b"{" + b" " * 300 + b"}", "oversized"),
        (b"x" * (10 * 1024 * 1024), "oversized"),
    ],
)
def test_sample_rejections(payload: bytes, reason: str) -> None:
    assert _reason(pl.decode_sample, payload) == reason


def test_sample_range_depends_on_signal() -> None:
    payload = _raw(value=1.2)
    assert pl.decode_sample(payload).value == 1.2  # no signal: no range to check
    assert pl.decode_sample(payload, "SLEV").value == 1.2
    assert _reason(pl.decode_sample, payload, "LOAD") == "out_of_range"
    assert _reason(pl.decode_sample, _raw(value=-5.0), "CFF") == "out_of_range"


def test_encoder_refuses_non_finite() -> None:
    with pytest.raises(pl.PayloadError, match="non_finite"):
        pl.encode_sample(1, 0.1, math.nan)


def _model_msg() -> pl.ModelMessage:
    model = paper_model()
    return model_message_from_matrix(model, PAPER_OPERATING_POINT, plant="mill", active_from_seq=12)


def test_model_round_trip_and_matrix() -> None:
    msg = _model_msg()
    back = pl.decode_model(pl.encode_model(msg))
    assert back == msg
    matrix = message_matrix(back)
    original = paper_model()
    assert matrix.elements == original.elements
    assert matrix.version == original.version == back.version
    assert matrix.sample_time_h == original.sample_time_h
    op = message_operating_point(back)
    for name in ("u0", "u_min", "u_max", "y0", "y_min", "y_max"):
        assert getattr(op, name).tolist() == getattr(PAPER_OPERATING_POINT, name).tolist()
    assert back.active_from_seq == 12 and back.plant == "mill"


def _model_dict() -> dict[str, object]:
    out: dict[str, object] = msgspec.to_builtins(_model_msg())
    return out


@pytest.mark.parametrize(
    ("edit", "reason"),
    [
        (lambda d: d.update(schema=3), "schema"),
        (lambda d: d["elements"].pop("g22"), "malformed"),
        (lambda d: d["elements"]["g11"].update(k=math.nan), "non_finite"),
        (lambda d: d["elements"]["g11"].update(a=-1.0), "out_of_range"),
        (lambda d: d["elements"]["g12"].update(th=-0.01), "out_of_range"),
        (lambda d: d.update(version=0), "out_of_range"),
        (lambda d: d.update(sample_time_h=0.0), "out_of_range"),
        (lambda d: d["limits"].update(LOAD=[0.5, 0.3]), "out_of_range"),
        (lambda d: d["limits"].pop("CFF"), "malformed"),
        (lambda d: d["operating_point"]["u0"].pop("MFS"), "malformed"),
        (lambda d: d.update(plant=""), "malformed"),
        (lambda d: d.update(cvs=["PSE", "PSE", "SLEV"]), "malformed"),
    ],
)
def test_model_rejections(edit: object, reason: str) -> None:
    data = _model_dict()
    edit(data)  # type: ignore[operator]
    assert _reason(pl.decode_model, json.dumps(data).encode()) == reason


def test_model_oversized() -> None:
    assert _reason(pl.decode_model, b" " * (pl.MAX_MESSAGE_BYTES + 1)) == "oversized"


def _approved() -> pl.ApprovedModel:
    model = paper_model().with_element("g21", paper_model()["g21"].__class__(1e-3, 1e-6, 0.0))
    return approved_from_matrix(
        model, plant="mill", proposal_id="p-1", approver="eve", base_version=1, note="ok"
    )


def test_approved_round_trip_and_matrix() -> None:
    msg = _approved()
    back = pl.decode_approved(pl.encode_approved(msg))
    assert back == msg
    base = paper_model()
    new = approved_matrix(back, base)
    assert new.version == base.version + 1
    assert new["g21"].k == 1e-3 and new["g11"] == base["g11"]
    assert set(back.elements) == set(ELEMENT_NAMES)


@pytest.mark.parametrize(
    ("edit", "reason"),
    [
        (lambda d: d.update(schema=99), "schema"),
        (lambda d: d["elements"].pop("g33"), "malformed"),
        (lambda d: d["elements"].update(g44={"k": 1.0, "a": 1.0, "th": 0.0}), "malformed"),
        (lambda d: d["elements"]["g21"].update(k=math.inf), "non_finite"),
        (lambda d: d.update(base_version=0), "out_of_range"),
        (lambda d: d.update(proposal_id=5), "malformed"),
        (lambda d: d.pop("approver"), "malformed"),
    ],
)
def test_approved_rejections(edit: object, reason: str) -> None:
    data: dict[str, object] = msgspec.to_builtins(_approved())
    edit(data)  # type: ignore[operator]
    assert _reason(pl.decode_approved, json.dumps(data).encode()) == reason


def test_event_round_trip_and_rejections() -> None:
    event = pl.ControllerEvent(
        schema=1, plant="mill", kind="refused", proposal_id="p-2", version=1,
        reason="gain sign of g21 flips", t_h=1.5, seq=540,
    )  # fmt: skip
    assert pl.decode_event(pl.encode_event(event)) == event
    data: dict[str, object] = msgspec.to_builtins(event)
    data["kind"] = "maybe"
    assert _reason(pl.decode_event, json.dumps(data).encode()) == "malformed"
    data["kind"] = "applied"
    data["t_h"] = math.nan
    assert _reason(pl.decode_event, json.dumps(data).encode()) == "non_finite"


def test_history_round_trip_and_rejections() -> None:
    msg = pl.HistoryReply(
        schema=1, plant="mill", seq_from=10, seq_to=13, sample_time_h=10 / 3600,
        mv={"CFF": [442.0, 443.0, 444.5]}, cv={"LOAD": [0.45, 0.46, 0.47]},
        sp={"LOAD": [0.5, 0.5, 0.5]}, model_versions=[_model_msg()],
    )  # fmt: skip
    assert pl.decode_history(pl.encode_history(msg)) == msg
    data: dict[str, object] = msgspec.to_builtins(msg)
    data["cv"] = {"LOAD": [0.45, 0.46]}
    assert _reason(pl.decode_history, json.dumps(data).encode()) == "malformed"
    data["cv"] = {"LOAD": [0.45, math.nan, 0.47]}
    assert _reason(pl.decode_history, json.dumps(data).encode()) == "non_finite"
    data["cv"] = {}
    data["seq_to"] = 5
    assert _reason(pl.decode_history, json.dumps(data).encode()) == "out_of_range"


def test_payload_error_vocabulary_is_closed() -> None:
    with pytest.raises(ValueError, match="unknown payload error reason"):
        pl.PayloadError("weird", "x")
    err = pl.PayloadError("schema", "v9")
    assert (err.reason, err.detail, str(err)) == ("schema", "v9", "schema: v9")


@pytest.mark.parametrize(
    "payload",
    [b"[" * 60000, b'{"a":' * 5000 + b"1" + b"}" * 5000, b"[" * 900 + b"]" * 900],
)
def test_deeply_nested_payloads_are_malformed_not_a_crash(payload: bytes) -> None:
    for decode in (pl.decode_model, pl.decode_approved, pl.decode_event, pl.decode_history):
        assert _reason(decode, payload) == "malformed"
    assert _reason(pl.decode_sample, payload) == "oversized"
