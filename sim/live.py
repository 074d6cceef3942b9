"""The plant and its MPC stepped one sample at a time, for as long as they are asked to.

:class:`LiveLoop` is what ``mpm sim`` runs (the Zenoh side lives in
:mod:`sim.publisher`): the scenario's perturbed plant under an MPC on the original
model, noise and disturbances drawn chunk by chunk (:class:`~sim.scenario_signals.ScenarioSignals`),
set-points from the scenario's schedule and any extra moves, then held. It records
every sample (for the history the simulator serves and for redesigns) and swaps the
controller's model at a sample boundary when an approved model passes
:func:`check_approved`. While the model is unchanged it computes exactly what
:func:`~sim.closed_loop.run_closed_loop` computes on the same plant and noise.
"""

from __future__ import annotations

import math
import secrets
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from monitor.wire.payload import SCHEMA_VERSION, ApprovedModel, HistoryReply, ModelMessage
from sim.model import ModelMatrix, paper_model
from sim.model_messages import approved_matrix, model_message_from_matrix
from sim.mpc import MPC, ControllerSettings
from sim.operating_point import PAPER_OPERATING_POINT, OperatingPoint
from sim.plan_execution import PlanExecutor
from sim.plant_spec import build_plant, controller_model
from sim.scenario import Scenario, SetpointChange
from sim.scenario_signals import ScenarioSignals

__all__ = ["LiveLoop", "ModelVersion", "SignalRecord", "check_approved"]

FloatArray = NDArray[np.float64]


class SignalRecord:
    """Every sample's MVs, CVs and set-points since sample 0, in growing arrays.

    Redesigns need the whole MV and CV record (the near-integrators remember all of
    it); that is 72 bytes a sample, 0.6 MB per plant-day.
    """

    def __init__(self, n_mv: int, n_cv: int, capacity: int = 4096) -> None:
        self.u = np.empty((capacity, n_mv))
        self.y = np.empty((capacity, n_cv))
        self.r = np.empty((capacity, n_cv))
        self.n = 0

    def append(self, y: FloatArray, u: FloatArray, r: FloatArray) -> None:
        if self.n == len(self.u):
            grow = len(self.u)
            self.u = np.concatenate([self.u, np.empty_like(self.u[:grow])])
            self.y = np.concatenate([self.y, np.empty_like(self.y[:grow])])
            self.r = np.concatenate([self.r, np.empty_like(self.r[:grow])])
        self.u[self.n] = u
        self.y[self.n] = y
        self.r[self.n] = r
        self.n += 1


@dataclass(frozen=True)
class ModelVersion:
    """One controller model and the first sample it computed."""

    model: ModelMatrix
    active_from_seq: int
    proposal_id: str | None = None
    approver: str | None = None


def check_approved(
    approved: ApprovedModel,
    current: ModelMatrix,
    *,
    plant: str,
    horizon_h: float,
) -> str | None:
    """Why the controller must refuse ``approved``, or ``None`` if it can use it.

    The reason starts with a short code: ``wrong_plant``, ``stale`` (not computed
    against the model in force), ``non_finite``, ``gain_sign`` (a gain changes sign),
    ``unstable`` (a pole ``a <= 0``), ``negative_delay`` or ``delay_horizon`` (a delay
    the controller cannot see within its prediction horizon ``horizon_h``).
    """
    if approved.plant != plant:
        return f"wrong_plant: approval for plant {approved.plant!r}, this controller runs {plant!r}"
    if approved.base_version != current.version:
        return (
            f"stale: computed against model version {approved.base_version}, "
            f"version {current.version} is in force"
        )
    for name, old in current.items():
        new = approved.elements[name]
        for p in ("k", "a", "th"):
            if not math.isfinite(getattr(new, p)):
                return f"non_finite: {name}.{p} is {getattr(new, p)!r}"
        if np.sign(new.k) != np.sign(old.k):
            return f"gain_sign: {name} gain {new.k:.6g} has the opposite sign of {old.k:.6g}"
        if not new.a > 0:
            return f"unstable: {name} pole a = {new.a:.6g} (must be > 0)"
        if new.th < 0:
            return f"negative_delay: {name} delay th = {new.th:.6g} h"
        if new.th >= horizon_h:
            return f"delay_horizon: {name} delay {new.th:.6g} h >= horizon {horizon_h:.6g} h"
    return None


class LiveLoop:
    """A scenario's plant under MPC, one :meth:`step` per sample, indefinitely.

    Parameters
    ----------
    scenario : Scenario
        Plant mismatch, noise, disturbances and set-point schedule.
    settings : ControllerSettings
        The MPC (from ``[controller]``).
    plant : str
        Plant id carried by every model message.
    seed : int, optional
        Seed of the noise and disturbances (default: the scenario's).
    extra_setpoints : set-point moves added to the scenario's schedule.
    chunk : samples of noise, disturbance and set-points prepared at a time.
    """

    def __init__(
        self,
        scenario: Scenario,
        settings: ControllerSettings,
        *,
        plant: str = "mill",
        seed: int | None = None,
        extra_setpoints: Sequence[SetpointChange] = (),
        noise_scale: float = 1.0,
        operating_point: OperatingPoint = PAPER_OPERATING_POINT,
        chunk: int = 360,
    ) -> None:
        if chunk < 1:
            raise ValueError("chunk must be >= 1")
        model = controller_model(scenario.plant, paper_model())
        self.plant_id = plant
        self.settings = settings
        self.op = operating_point
        self.scenario = replace(
            scenario, setpoints=tuple(scenario.setpoints) + tuple(extra_setpoints)
        )
        self.sample_time_h = model.sample_time_h
        self.seed = scenario.seed if seed is None else seed
        self.run_id = secrets.token_hex(8)  # this run's name (a resumed run takes its own)
        self.signals = ScenarioSignals(self.scenario, self.seed, self.sample_time_h, noise_scale)
        n_cv, n_mv = model.shape
        empty = np.empty((0, n_cv))
        self.plant = build_plant(
            scenario.plant,
            scenario.plant_model(model, 0.0),
            operating_point,
            empty,
            empty,
            later=scenario.plant_changes(model),
        )
        self.controller = MPC(model, settings, operating_point)
        self.versions: list[ModelVersion] = [ModelVersion(model, 0)]
        self.record = SignalRecord(n_mv, n_cv)
        self.chunk = chunk
        self._r = np.empty((0, n_cv))
        self._r_first = 0
        self.n = 0
        self.plans: PlanExecutor | None = None

    @property
    def model(self) -> ModelMatrix:
        """The controller's model in force."""
        return self.versions[-1].model

    @property
    def version(self) -> int:
        return self.model.version

    @property
    def horizon_h(self) -> float:
        return self.settings.prediction_horizon * self.sample_time_h

    def time_of(self, seq: int) -> float:
        """Plant time of sample ``seq``, h (the same floats as ``sample_times``)."""
        return float(seq) * self.sample_time_h

    def _prepare(self) -> None:
        noise, disturbance = self.signals.next(self.chunk)
        self.plant.extend(noise, disturbance)
        times = (self.n + np.arange(self.chunk)).astype(float) * self.sample_time_h
        self._r = self.scenario.setpoint_schedule(self.op.y0, times)
        self._r_first = self.n

    def step(self) -> tuple[int, FloatArray, FloatArray, FloatArray]:
        """One sample: measure, control, hold. Returns ``(seq, y, u, r)`` (absolute)."""
        if self.n >= self.plant.n_samples:
            self._prepare()
        n = self.n
        y = self.plant.measure()
        r = self._r[n - self._r_first]
        if self.plans is not None:  # an approved excitation plan (sim.plan_execution)
            self.plans.watch(n, y)
            r = self.plans.setpoints(n, r)
        u = self.controller.step(y, r).u
        self.plant.apply(u)
        self.record.append(y, u, r)
        self.n = n + 1
        return n, y, u, r

    # -- redesign ---------------------------------------------------------------------
    def check(self, approved: ApprovedModel) -> str | None:
        """Why ``approved`` cannot be used now (see :func:`check_approved`), else ``None``."""
        return check_approved(approved, self.model, plant=self.plant_id, horizon_h=self.horizon_h)

    def apply(self, approved: ApprovedModel) -> ModelVersion:
        """Redesign the MPC with ``approved`` from the next sample on (QP built once).

        The new controller's estimator is restarted from the recorded MVs and CVs, and
        the version is bumped. Call :meth:`check` first.
        """
        model = approved_matrix(approved, self.model)
        controller = MPC(model, self.settings, self.op)
        m = self.record.n
        controller.restart_from(self.record.u[:m], self.record.y[:m])
        self.controller = controller
        version = ModelVersion(model, self.n, approved.proposal_id, approved.approver)
        self.versions.append(version)
        return version

    # -- messages ---------------------------------------------------------------------
    def model_message(self, version: ModelVersion | None = None) -> ModelMessage:
        """The bus message of ``version`` (default: the model in force)."""
        v = version or self.versions[-1]
        return model_message_from_matrix(
            v.model,
            self.op,
            plant=self.plant_id,
            active_from_seq=v.active_from_seq,
            proposal_id=v.proposal_id,
            approver=v.approver,
            run_id=self.run_id,
        )

    def history(self, from_seq: int, to_seq: int, max_samples: int) -> HistoryReply:
        """Samples ``from_seq <= n < to_seq``, clipped to what exists and the last
        ``max_samples``, with every model in force over them."""
        hi = max(0, min(to_seq, self.record.n))
        lo = max(0, from_seq, self.record.n - max_samples)
        lo = min(lo, hi)
        rec = self.record
        m = self.model
        in_force = [
            v
            for i, v in enumerate(self.versions)
            if v.active_from_seq < max(hi, lo + 1)
            and (i + 1 == len(self.versions) or self.versions[i + 1].active_from_seq > lo)
        ]
        return HistoryReply(
            schema=SCHEMA_VERSION,
            plant=self.plant_id,
            seq_from=lo,
            seq_to=hi,
            sample_time_h=self.sample_time_h,
            mv={name: rec.u[lo:hi, j].tolist() for j, name in enumerate(m.mv_names)},
            cv={name: rec.y[lo:hi, i].tolist() for i, name in enumerate(m.cv_names)},
            sp={name: rec.r[lo:hi, i].tolist() for i, name in enumerate(m.cv_names)},
            model_versions=[self.model_message(v) for v in in_force],
        )
