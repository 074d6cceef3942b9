"""The MPC: hard MV bounds, soft CV bounds, back ends, fast path, offset.

Closed loops use the paper's plant = model (``sim.plant.LinearPlant``), noise drawn from
an explicit ``np.random.default_rng(seed)``, and the paper's LOAD set-point step
0.45 -> 0.50 at 1 h unless a test says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pytest

from sim.closed_loop import Trajectory, run_closed_loop
from sim.model import SAMPLE_TIME_H, paper_model
from sim.mpc import MPC, ControllerSettings
from sim.operating_point import PAPER_OPERATING_POINT, OperatingPoint
from sim.plant import LinearPlant
from sim.qp import QPBackend, QPResult, make_backend

T = SAMPLE_TIME_H
OP = PAPER_OPERATING_POINT
LOAD = 1
NOISE_STD = np.array([0.0005, 0.0005, 0.05])  # the bundled scenarios' [noise]
MV_RANGE = OP.u_max - OP.u_min
OSQP_WARNING = "ignore:The default value of raise_error:PendingDeprecationWarning"


def _grid(hours: float) -> np.ndarray:
    return np.arange(round(hours / T)) * T


def _setpoints(t: np.ndarray, load_sp: float, at_h: float = 1.0) -> np.ndarray:
    r = np.tile(OP.y0, (len(t), 1))
    r[t >= at_h - 1e-12, LOAD] = load_sp
    return r


def _noise(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, 3)) * NOISE_STD


def _run(
    controller: MPC,
    *,
    hours: float = 3.0,
    load_sp: float = 0.50,
    at_h: float = 1.0,
    seed: int | None = 11,
    disturbance: np.ndarray | None = None,
    op: OperatingPoint = OP,
) -> Trajectory:
    t = _grid(hours)
    noise = _noise(len(t), seed) if seed is not None else np.zeros((len(t), 3))
    dist = disturbance if disturbance is not None else np.zeros((len(t), 3))
    plant = LinearPlant(paper_model(), op, noise, dist)
    return run_closed_loop(plant, controller, _setpoints(t, load_sp, at_h), t)


@dataclass
class SolveCall:
    """One call of a back end's solve: the data handed in and the result (None if raised)."""

    f: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    result: QPResult | None = None


class RecordingBackend(QPBackend):
    """Wraps a back end and records every solve."""

    name = "recording"

    def __init__(self, inner: QPBackend) -> None:
        super().__init__(inner.tolerance)
        self.inner = inner
        self.calls: list[SolveCall] = []

    def setup(self, H, A, bound_lower, bound_upper):  # type: ignore[no-untyped-def]
        self.inner.setup(H, A, bound_lower, bound_upper)

    def solve(self, f, lb, ub):  # type: ignore[no-untyped-def]
        call = SolveCall(np.array(f), np.array(lb), np.array(ub))
        self.calls.append(call)
        call.result = self.inner.solve(f, lb, ub)
        return call.result


def _sync(dst: MPC, src: MPC) -> None:
    """Give ``dst`` the internal state of ``src`` so both solve the same QP next step."""
    dst.x = src.x.copy()
    dst.u_prev = src.u_prev.copy()
    dst.bias = src.bias.copy()


def _move_tolerance(tolerance: float) -> np.ndarray:
    """Allowed |u difference| per MV between two solutions of the same QP.

    The back ends' tolerance is on the scaled problem's residuals, whose MV rows are MV
    values in MV units; allow 100 tolerances of each MV's range for conditioning.
    """
    return 100.0 * tolerance * MV_RANGE


# -- (a) hard MV bounds ----------------------------------------------------------------

NARROW_OP = replace(OP, u_min=np.array([430.0, 95.0, 255.0]), u_max=np.array([455.0, 105.0, 280.0]))


@pytest.mark.parametrize("op", [OP, NARROW_OP], ids=["paper-bounds", "narrow-bounds"])
def test_mvs_never_leave_their_hard_bounds(op: OperatingPoint) -> None:
    rec = RecordingBackend(make_backend("daqp"))
    ctrl = MPC(paper_model(), ControllerSettings(), op, backend=rec)
    tr = _run(ctrl, op=op)
    assert np.all(np.isfinite(tr.u))
    assert np.all(tr.u >= op.u_min) and np.all(tr.u <= op.u_max)
    assert getattr(ctrl, "solver_failures", 0) == 0
    # Not only the final clip: the solver's own first move respects the bounds.
    solver_steps = np.flatnonzero(tr.used_solver)
    assert len(solver_steps) == len(rec.calls) > 0
    for n, call in zip(solver_steps, rec.calls, strict=True):
        res = call.result
        assert res is not None
        u_prev = tr.u[n - 1] if n > 0 else op.u0
        planned = u_prev + (res.z * ctrl.D)[ctrl.n_cv : ctrl.n_cv + ctrl.n_mv]
        assert np.all(planned >= op.u_min - 1e-6) and np.all(planned <= op.u_max + 1e-6), n
    if op is NARROW_OP:  # the narrow box must bind, or the test proves nothing
        at_bound = np.isclose(tr.u, op.u_min, atol=1e-9) | np.isclose(tr.u, op.u_max, atol=1e-9)
        assert at_bound.any(axis=0).sum() >= 2


# -- (b) set-point outside the CV bounds -----------------------------------------------


@pytest.fixture(scope="module")
def outside_bound_run() -> tuple[MPC, Trajectory]:
    ctrl = MPC(paper_model(), ControllerSettings(), OP)
    return ctrl, _run(ctrl, load_sp=0.55, seed=23)


def test_setpoint_outside_bound_stays_feasible(outside_bound_run: tuple[MPC, Trajectory]) -> None:
    ctrl, tr = outside_bound_run
    assert OP.y_max[LOAD] == 0.50 < tr.r[-1, LOAD] == 0.55
    assert np.all(np.isfinite(tr.u))
    assert np.all(tr.u >= OP.u_min) and np.all(tr.u <= OP.u_max)
    assert getattr(ctrl, "solver_failures", 0) == 0
    assert np.all(np.isfinite(tr.slack)) and np.all(tr.slack >= 0)
    assert tr.slack[:, LOAD].max() > 0.0, "the LOAD slack is never used"


def test_setpoint_outside_bound_overshoot_is_small(
    outside_bound_run: tuple[MPC, Trajectory],
) -> None:
    """A soft bound with a large penalty holds the noise-free LOAD near 0.50.

    "Small" = 5% of the distance between the set-point (0.55) and the bound (0.50).
    """
    _ctrl, tr = outside_bound_run
    overshoot = tr.y_true[:, LOAD].max() - OP.y_max[LOAD]
    assert overshoot <= 0.05 * (0.55 - 0.50), (
        f"noise-free LOAD exceeds its soft bound 0.50 by {overshoot:.4f} "
        f"(final LOAD {tr.y_true[-1, LOAD]:.4f}, max slack {tr.slack[:, LOAD].max():.4f})"
    )


# -- (c) DAQP and OSQP agree -----------------------------------------------------------


def test_osqp_backend_solves_without_warnings() -> None:
    """pytest turns warnings into errors; the back end must not emit any per solve."""
    backend = make_backend("osqp", 1e-6)
    H = np.array([[2.0, 0.5], [0.5, 1.0]])
    A = np.array([[1.0, 1.0]])
    backend.setup(H, A, np.zeros(1), np.full(1, np.inf))
    res = backend.solve(np.array([-1.0, -1.0]), np.array([-1e30]), np.array([0.5]))
    assert np.all(np.isfinite(res.z))


# OSQP's per-solve warning is a separate defect (test_osqp_backend_solves_without_warnings);
# ignoring it here lets this test judge the accuracy of the moves on their own.
@pytest.mark.filterwarnings(OSQP_WARNING)
def test_daqp_and_osqp_give_the_same_moves() -> None:
    """Drive both controllers with the DAQP closed loop's measurements and internal state.

    At each compared step the OSQP controller gets the DAQP controller's state, so both
    solve the same QP; OSQP is called on 12 solver steps through the LOAD transient
    (each OSQP solve costs up to ~0.5 s here).
    """
    model = paper_model()
    daqp_ctrl = MPC(model, ControllerSettings(backend="daqp"), OP)
    osqp_ctrl = MPC(model, ControllerSettings(backend="osqp"), OP)
    tol = max(daqp_ctrl.backend.tolerance, osqp_ctrl.backend.tolerance)
    allowed = _move_tolerance(tol)
    t = _grid(2.0)
    plant = LinearPlant(model, OP, _noise(len(t), 5), np.zeros((len(t), 3)))
    r = _setpoints(t, 0.50)
    compared: list[tuple[int, np.ndarray]] = []
    failures = []
    solver_seen = 0
    for n in range(len(t)):
        y = plant.measure()
        _sync(osqp_ctrl, daqp_ctrl)
        a = daqp_ctrl.step(y, r[n])
        assert not getattr(a, "solver_failed", False)
        if a.used_solver:
            solver_seen += 1
            if solver_seen % 9 == 1 and len(compared) < 12:
                b = osqp_ctrl.step(y, r[n])
                assert b.used_solver
                if getattr(b, "solver_failed", False):
                    failures.append(n)
                compared.append((n, np.abs(a.u - b.u)))
        plant.apply(a.u)
    assert len(compared) == 12
    diffs = np.array([d for _, d in compared])
    worst = int(np.argmax((diffs / allowed).max(axis=1)))
    assert not failures and np.all(diffs <= allowed), (
        f"OSQP (tolerance {osqp_ctrl.backend.tolerance:g}) vs DAQP over {len(compared)} solver "
        f"steps: max |du| per MV {diffs.max(axis=0)} (allowed {allowed}); worst at sample "
        f"{compared[worst][0]}; OSQP failures at samples {failures}"
    )


# -- (d) the unconstrained fast path ---------------------------------------------------


class _AlwaysViolated:
    """Stands in for ``MPC.A_con`` in the fast-path feasibility check only.

    ``MPC.step`` uses ``A_con`` solely to test the unconstrained optimum against the
    bounds (the back end was set up with the real matrix at construction), so this makes
    the controller hand every step, with the same f, lb and ub, to its QP back end.
    """

    def __init__(self, A: np.ndarray) -> None:
        self.shape = A.shape

    def __matmul__(self, z: np.ndarray) -> np.ndarray:
        return np.full(self.shape[0], np.inf)


@pytest.mark.parametrize(
    ("load_sp", "at_h", "hours", "seed", "min_move"),
    [
        # at rest under noise (the first hour), then the solver takes over at the step
        pytest.param(0.50, 1.0, 3.0, 31, 0.0, id="paper-step-noisy"),
        # a step small enough for the fast path to carry large moves (> 1 MV unit/sample)
        pytest.param(0.46, 0.1, 1.0, None, 1.0, id="small-step-noise-free"),
    ],
)
def test_fast_path_move_equals_the_qp_solution(
    load_sp: float, at_h: float, hours: float, seed: int | None, min_move: float
) -> None:
    model = paper_model()
    fast = MPC(model, ControllerSettings(), OP)
    rec = RecordingBackend(make_backend("daqp"))
    forced = MPC(model, ControllerSettings(), OP, backend=rec)
    forced.A_con = _AlwaysViolated(forced.A_con)  # type: ignore[assignment]
    t = _grid(hours)
    noise = _noise(len(t), seed) if seed is not None else np.zeros((len(t), 3))
    plant = LinearPlant(model, OP, noise, np.zeros((len(t), 3)))
    r = _setpoints(t, load_sp, at_h)
    allowed = _move_tolerance(rec.tolerance)
    n_fast = 0
    biggest_move = 0.0
    worst = np.zeros(3)
    for n in range(len(t)):
        y = plant.measure()
        _sync(forced, fast)
        u_before = OP.u0 + fast.u_prev
        a = fast.step(y, r[n])
        b = forced.step(y, r[n])
        assert b.used_solver and rec.calls[-1].result is not None
        if not a.used_solver:
            n_fast += 1
            biggest_move = max(biggest_move, float(np.max(np.abs(a.u - u_before))))
            worst = np.maximum(worst, np.abs(a.u - b.u))
            assert np.all(a.slack == 0.0)
        plant.apply(a.u)
    assert n_fast >= 100, "too few fast-path steps to test"
    assert biggest_move >= min_move
    assert np.all(worst <= allowed), f"fast path vs forced QP: max |du| {worst} (allowed {allowed})"


# -- (e) offset-free -------------------------------------------------------------------


@pytest.mark.parametrize("offset", ["filtered", "bias"])
def test_offset_free_under_a_load_step_disturbance(offset: str) -> None:
    settings = ControllerSettings(offset=offset)
    # Allow 4 h for the loop plus ten time constants of the filtered correction.
    filter_h = 10 * T / settings.offset_gain[LOAD] if offset == "filtered" else 0.0
    settle_h = 4.0 + filter_h
    hours = 1.0 + settle_h + 1.0
    t = _grid(hours)
    dist = np.zeros((len(t), 3))
    dist[t >= 1.0 - 1e-12, LOAD] = 0.01  # unmeasured, constant after 1 h
    ctrl = MPC(paper_model(), settings, OP)
    tr = _run(ctrl, hours=hours, load_sp=0.45, seed=None, disturbance=dist)
    assert tr.y_true[t >= 1.0, LOAD].max() > 0.45 + 0.005  # the disturbance did hit LOAD
    late = t >= hours - 1.0
    err = np.abs(tr.y_true[late, LOAD] - 0.45)
    assert err.max() <= 1e-4, f"LOAD offset {err.max():.2e} after {settle_h:.1f} h ({offset})"
    assert np.abs(tr.y_true[late, 0] - OP.y0[0]).max() <= 1e-4  # PSE is back too


# -- (f) both offset corrections run ---------------------------------------------------


def test_bias_and_filtered_offsets_both_run() -> None:
    runs = {}
    for offset in ("bias", "filtered"):
        ctrl = MPC(paper_model(), ControllerSettings(offset=offset), OP)
        tr = _run(ctrl, seed=41)
        assert np.all(np.isfinite(tr.u)) and np.all(np.isfinite(tr.y))
        assert np.all(tr.u >= OP.u_min) and np.all(tr.u <= OP.u_max)
        late = tr.t_h >= 2.5
        # LOAD follows its set-point step to 0.50 (within a tenth of the step)
        assert abs(tr.y_true[late, LOAD].mean() - 0.50) <= 0.005, offset
        runs[offset] = tr
    # The setting takes effect: the two corrections give different moves on the same noise.
    assert np.max(np.abs(runs["bias"].u - runs["filtered"].u)) > 1e-3
