"""The controller's model as it travels on the bus: model objects <-> wire payloads.

The wire contract (:mod:`monitor.wire.payload`) describes a model in plain terms
(names, units, ``k``/``a``/``th`` per element, operating point and limits); this
module converts between that description and :class:`~sim.model.ModelMatrix` /
:class:`~sim.operating_point.OperatingPoint`, for the simulator and the monitor alike.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from monitor.wire.checks import check_model
from monitor.wire.payload import (
    SCHEMA_VERSION,
    ApprovedModel,
    ElementParams,
    ModelMessage,
    OperatingPointMessage,
)
from sim.model import CV_UNITS, MV_UNITS, Element, ModelMatrix
from sim.operating_point import OperatingPoint

__all__ = [
    "approved_from_matrix",
    "approved_matrix",
    "message_matrix",
    "message_operating_point",
    "model_message_from_matrix",
]


def _element(p: ElementParams) -> Element:
    return Element(k=p.k, a=p.a, th=p.th)


def message_matrix(msg: ModelMessage) -> ModelMatrix:
    """The :class:`~sim.model.ModelMatrix` a model message describes (with its version)."""
    rows = tuple(
        tuple(_element(msg.elements[f"g{i + 1}{j + 1}"]) for j in range(len(msg.mvs)))
        for i in range(len(msg.cvs))
    )
    cv_units = {cv: msg.units.get(cv, CV_UNITS.get(cv, "")) for cv in msg.cvs}
    mv_units = {mv: msg.units.get(mv, MV_UNITS.get(mv, "")) for mv in msg.mvs}
    return ModelMatrix(
        elements=rows,
        cv_names=tuple(msg.cvs),
        mv_names=tuple(msg.mvs),
        cv_units=cv_units,
        mv_units=mv_units,
        sample_time_h=msg.sample_time_h,
        version=msg.version,
    )


def message_operating_point(msg: ModelMessage) -> OperatingPoint:
    """The operating point and limits of a model message, as the controller uses them."""

    def arr(values: Sequence[float]) -> np.ndarray:
        return np.array(values, dtype=float)

    op = msg.operating_point
    return OperatingPoint(
        u0=arr([op.u0[m] for m in msg.mvs]),
        u_min=arr([msg.limits[m][0] for m in msg.mvs]),
        u_max=arr([msg.limits[m][1] for m in msg.mvs]),
        y0=arr([op.y0[c] for c in msg.cvs]),
        y_min=arr([msg.limits[c][0] for c in msg.cvs]),
        y_max=arr([msg.limits[c][1] for c in msg.cvs]),
    )


def approved_matrix(msg: ApprovedModel, base: ModelMatrix) -> ModelMatrix:
    """``base`` with every element replaced by the approval's (version bumped once)."""
    return base.with_elements({n: _element(p) for n, p in msg.elements.items()})


def model_message_from_matrix(
    model: ModelMatrix,
    operating_point: OperatingPoint,
    *,
    plant: str,
    active_from_seq: int = 0,
    proposal_id: str | None = None,
    approver: str | None = None,
    run_id: str | None = None,
) -> ModelMessage:
    """The message describing ``model`` (its ``version``) around ``operating_point``."""
    cvs, mvs = list(model.cv_names), list(model.mv_names)
    op = operating_point
    limits: dict[str, tuple[float, float]] = {}
    for i, cv in enumerate(cvs):
        limits[cv] = (float(op.y_min[i]), float(op.y_max[i]))
    for j, mv in enumerate(mvs):
        limits[mv] = (float(op.u_min[j]), float(op.u_max[j]))
    msg = ModelMessage(
        schema=SCHEMA_VERSION,
        plant=plant,
        version=model.version,
        active_from_seq=active_from_seq,
        sample_time_h=model.sample_time_h,
        cvs=cvs,
        mvs=mvs,
        elements={
            f"g{i + 1}{j + 1}": ElementParams(e.k, e.a, e.th)
            for i, row in enumerate(model.elements)
            for j, e in enumerate(row)
        },
        operating_point=OperatingPointMessage(
            u0={mv: float(op.u0[j]) for j, mv in enumerate(mvs)},
            y0={cv: float(op.y0[i]) for i, cv in enumerate(cvs)},
        ),
        limits=limits,
        units={**dict(model.cv_units), **dict(model.mv_units)},
        proposal_id=proposal_id,
        approver=approver,
        run_id=run_id,
    )
    check_model(msg)
    return msg


def approved_from_matrix(
    model: ModelMatrix,
    *,
    plant: str,
    proposal_id: str,
    approver: str,
    base_version: int,
    note: str = "",
) -> ApprovedModel:
    """An approval carrying every element of ``model`` (what the gate publishes)."""
    return ApprovedModel(
        schema=SCHEMA_VERSION,
        plant=plant,
        proposal_id=proposal_id,
        approver=approver,
        base_version=base_version,
        elements={name: ElementParams(e.k, e.a, e.th) for name, e in model.items()},
        note=note,
    )
