"""Condensed linear MPC of the paper (section 3), in deviation variables.

Prediction horizon ``Np`` samples, ``Nb`` blocked moves per MV every ``block``
samples (the paper: 800, 100 / 5 = 20), MVs held after the control horizon. Cost
(MATLAB MPC Toolbox convention, weights inside the square)::

    sum_i |Wy (r - y[k+i])|^2 + sum_m |Wdu du_m|^2 + sum_i |Wu (u[k+i] - u_target)|^2
        + rho2 |s|^2 + rho1 sum(s)

MV bounds are hard, CV bounds soft through one slack per CV. The prediction is the
controller model run open-loop on the applied MVs plus a measured-minus-model
correction (the IMC structure of the paper's Fig. 4), either instantaneous or
filtered (:class:`OffsetCorrection`).

The QP (decision vector ``[s, du]``, Jacobi-scaled) is built once per model; per
step only its linear term and bounds change. When the unconstrained optimum meets
every constraint it is returned without calling the solver.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy import linalg, signal

from monitor.errors import ConfigError, SolverError
from sim.lti import ElementState, StateSpace, simulate_elements
from sim.model import ModelMatrix
from sim.model_file import ModelFile
from sim.operating_point import OperatingPoint
from sim.qp import QPBackend, make_backend

__all__ = ["MPC", "ControllerSettings", "MPCStep", "check_sizes", "settings_for_model_file"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ControllerSettings:
    """Numeric MPC settings in model units (see ``monitor.config`` for the file form).

    The defaults are those of the packaged ``mpm.toml`` (README: "The controller").

    Attributes
    ----------
    wy : (n_cv,) CV weights per model unit (a % weight of 100 on a fraction is 1e4).
    wdu : (n_mv,) MV-move weights per MV unit.
    wu : (n_mv,) MV-target weights per MV unit; ``u_target`` defaults to the operating point.
    offset : ``"bias"`` (instantaneous measured-minus-model) or ``"filtered"``.
    offset_gain : (n_cv,) first-order gain per sample of the filtered correction.
    constrained_steps : prediction steps (1-based) at which CV bounds are imposed.
    """

    prediction_horizon: int = 800
    control_horizon: int = 100
    block: int = 5
    wy: tuple[float, ...] = (1e4, 1e4, 1.0)
    wdu: tuple[float, ...] = (3.0, 3.0, 3.0)
    wu: tuple[float, ...] = (0.1, 3.0, 0.1)
    u_target: tuple[float, ...] | None = None
    offset: str = "filtered"
    offset_gain: tuple[float, ...] = (0.002, 0.002, 0.002)
    soft_quadratic: float = 1e13
    soft_linear: float = 1e6
    constrained_steps: tuple[int, ...] = field(
        default_factory=lambda: tuple(range(5, 101, 5)) + tuple(range(125, 801, 25))
    )
    backend: str = "daqp"
    tolerance: float = 1e-8
    osqp_tolerance: float = 1e-5

    def backend_tolerance(self) -> float:
        """The feasibility tolerance of the chosen back end (ADMM cannot reach 1e-8 here)."""
        return self.osqp_tolerance if self.backend == "osqp" else self.tolerance

    @property
    def n_blocks(self) -> int:
        return -(-self.control_horizon // self.block)


# the [controller] key behind each per-CV or per-MV setting, for the refusal's message
_SIZED = (
    ("wy", "cv", "cv_weights"),
    ("offset_gain", "cv", "offset_gain"),
    ("wdu", "mv", "mv_rate_weights"),
    ("wu", "mv", "mv_target_weights"),
    ("u_target", "mv", "mv_targets"),
)


def check_sizes(settings: ControllerSettings, model: ModelMatrix, source: str = "") -> None:
    """Refuse settings whose per-CV or per-MV values do not match ``model``'s size.

    Raises
    ------
    ConfigError
        One line naming ``source`` (the file the model came from) and the key.
    """
    n = {"cv": len(model.cv_names), "mv": len(model.mv_names)}
    for attr, kind, key in _SIZED:
        values = getattr(settings, attr)
        if values is None or len(values) == n[kind]:
            continue
        names = ", ".join(model.cv_names if kind == "cv" else model.mv_names)
        where = f"{source}: " if source else ""
        raise ConfigError(
            f"{where}controller.{key}: {len(values)} values for a model with {n[kind]} "
            f"{kind.upper()}s ({names}); give the weights in the model file "
            "(cvs[i].weight, mvs[j].move_weight, mvs[j].target_weight)"
        )


def settings_for_model_file(
    settings: ControllerSettings, model_file: ModelFile
) -> ControllerSettings:
    """``settings`` with the weights of ``model_file`` (sized to it, see
    :meth:`ModelFile.mpc_weights`), the MV targets at its operating point and the
    offset filter's first gain for every CV."""
    w = model_file.mpc_weights()
    n_cv = len(model_file.model.cv_names)
    return replace(
        settings,
        wy=w.wy,
        wdu=w.wdu,
        wu=w.wu,
        u_target=None,
        offset_gain=(settings.offset_gain[0],) * n_cv,
    )


@dataclass
class MPCStep:
    """What one controller step did (for benchmarks and reports)."""

    u: FloatArray
    solve_s: float
    used_solver: bool
    iterations: int
    slack: FloatArray
    solver_failed: bool = False


class MPC:
    """The controller: build once per model, then :meth:`step` once per sample."""

    def __init__(
        self,
        model: ModelMatrix,
        settings: ControllerSettings,
        operating_point: OperatingPoint,
        backend: QPBackend | None = None,
    ) -> None:
        check_sizes(settings, model)
        self.model = model
        self.settings = settings
        self.op = operating_point
        self.ss = StateSpace(model)
        n_cv, n_mv = model.shape
        self.n_cv, self.n_mv = n_cv, n_mv
        self.u_target = (
            np.asarray(settings.u_target, float) - operating_point.u0
            if settings.u_target is not None
            else np.zeros(n_mv)
        )
        self._build()
        self.backend = backend or make_backend(settings.backend, settings.backend_tolerance())
        self.backend.setup(self.H, self.A_con, np.zeros(n_cv), np.full(n_cv, np.inf))
        self.reset()

    # -- construction -----------------------------------------------------------------
    def _build(self) -> None:
        s = self.settings
        ss = self.ss
        n_cv, n_mv = self.n_cv, self.n_mv
        Np, Nb, blk = s.prediction_horizon, s.n_blocks, s.block
        nx = ss.n_states
        # Augmented state [x; u_prev] with input du (u = u_prev + du).
        Aa = np.block([[ss.A, ss.B], [np.zeros((n_mv, nx)), np.eye(n_mv)]])
        Ba = np.vstack([ss.B, np.eye(n_mv)])
        Ca = np.hstack([ss.C, np.zeros((n_cv, n_mv))])
        nxa = nx + n_mv
        F = np.empty((Np, n_cv, nxa))
        G = np.empty((Np + 1, n_cv, n_mv))  # G[l] = Ca Aa^(l-1) Ba, response at lag l
        G[0] = 0.0
        P = Ca.copy()  # Ca Aa^(i-1)
        for i in range(1, Np + 1):
            G[i] = P @ Ba
            P = P @ Aa
            F[i - 1] = P
        # Phi[i-1, :, m, j]: effect of block m's move of MV j on y[k+i].
        Phi = np.zeros((Np, n_cv, Nb, n_mv))
        lags = np.arange(1, Np + 1)
        for m in range(Nb):
            lag = lags - blk * m
            ok = lag >= 1
            Phi[ok, :, m, :] = G[lag[ok]]
        Phi2 = Phi.reshape(Np * n_cv, Nb * n_mv)
        F2 = F.reshape(Np * n_cv, nxa)
        wy2 = np.tile(np.asarray(s.wy, float) ** 2, Np)
        PhiQ = Phi2.T * wy2  # Phi' Q
        # u[k+i] = u_prev + M_i du for i = 0..Np-1: M_i sums the blocks started by i.
        started = np.minimum(np.arange(Np) // blk + 1, Nb)  # blocks started at step i
        # Block m is in u[k+i] when started_i > m: count[m] such steps, and blocks m and m2
        # are both in for overlap[m, m2] = count[max(m, m2)] steps (sum_i M_i' W M_i).
        count = np.sum(started[None, :] > np.arange(Nb)[:, None], axis=1).astype(float)
        overlap = count[np.maximum.outer(np.arange(Nb), np.arange(Nb))]
        wu2 = np.asarray(s.wu, float) ** 2
        Hu = np.kron(overlap, np.diag(wu2))
        Gu = np.kron(count[:, None], np.diag(wu2))  # sum_i M_i' Wu2
        Hdu = np.diag(np.tile(np.asarray(s.wdu, float) ** 2, Nb))
        H_du = PhiQ @ Phi2 + Hdu + Hu
        self._Gx = PhiQ @ F2
        self._Gd = PhiQ @ np.tile(np.eye(n_cv), (Np, 1))
        self._Gu = Gu
        # Full decision vector z = [s (n_cv), du (Nb*n_mv)], then Jacobi scaling z = D zs.
        nz = n_cv + Nb * n_mv
        H = np.zeros((nz, nz))
        H[:n_cv, :n_cv] = np.eye(n_cv) * s.soft_quadratic
        H[n_cv:, n_cv:] = H_du
        H = 0.5 * (H + H.T)
        D = 1.0 / np.sqrt(np.diag(H))
        self.D = D
        self.H = H * np.outer(D, D)
        self._f_slack = np.full(n_cv, s.soft_linear) * D[:n_cv]
        # Constraints on the scaled vector: MV values at each block start, CV bounds.
        cum = np.kron(np.tril(np.ones((Nb, Nb))), np.eye(n_mv))  # u at block m = u_prev + cum du
        steps = np.array([i for i in s.constrained_steps if 1 <= i <= Np], dtype=int)
        self.steps = steps
        PhiC = Phi[steps - 1].reshape(len(steps) * n_cv, Nb * n_mv)
        self._Fc = F[steps - 1].reshape(len(steps) * n_cv, nxa)
        slack_map = np.tile(np.eye(n_cv), (len(steps), 1))
        A_mv = np.hstack([np.zeros((Nb * n_mv, n_cv)), cum])
        A_up = np.hstack([-slack_map, PhiC])
        A_lo = np.hstack([slack_map, PhiC])
        A = np.vstack([A_mv, A_up, A_lo])
        self.A_con = A * D[None, :]
        # Unconstrained minimiser of the move block: du = K f_du (K = -H_du^-1, SPD inverse).
        chol = linalg.cho_factor(self.H[n_cv:, n_cv:])
        self._K = -linalg.cho_solve(chol, np.eye(Nb * n_mv))
        self._zeros_mv = np.zeros((Nb, n_mv))
        self._neg_inf_cv = np.full(len(steps) * n_cv, -1e30)
        self._pos_inf_cv = np.full(len(steps) * n_cv, 1e30)
        self.n_mv_rows = Nb * n_mv
        self.n_cv_rows = len(steps) * n_cv
        self.n_variables = nz
        self.n_constraints = A.shape[0] + n_cv

    # -- running ------------------------------------------------------------------------
    def reset(self) -> None:
        """Start from steady state at the operating point."""
        self.x = np.zeros(self.ss.n_states)
        self.u_prev = np.zeros(self.n_mv)
        self.bias = np.zeros(self.n_cv)
        self.solver_failures = 0

    def restart_from(self, u: FloatArray, y: FloatArray) -> None:
        """Set the estimator as if this controller had run over a recorded history.

        Used when the controller is redesigned with a new model mid-run: its internal
        model state and offset correction are those its own model gives on what really
        happened, so it takes over from the old controller without a bump.

        Parameters
        ----------
        u : (m, n_mv) absolute MVs applied at samples ``0..m-1`` (MV units).
        y : (m, n_cv) absolute CVs measured at those samples (CV units).
            The plant is at rest at the operating point before sample 0.
        """
        u_dev = np.asarray(u, float) - self.op.u0
        y_dev = np.asarray(y, float) - self.op.y0
        m = len(u_dev)
        self.reset()
        if m == 0:
            return
        # Element outputs at samples 0..m (the output at m needs inputs up to m-1 only).
        el = simulate_elements(self.model, np.vstack([u_dev, np.zeros((1, self.n_mv))]))
        n_hist = self.ss.n_hist
        past = np.zeros((self.n_mv, n_hist))
        k = min(n_hist, m)
        past[:, :k] = u_dev[m - 1 :: -1][:k].T if m > k else u_dev[::-1].T
        self.x = self.ss.state_from(ElementState(el[m], past))
        raw = y_dev - el[:m].sum(axis=2)
        if self.settings.offset == "bias":
            self.bias = raw[-1].copy()
        else:
            g = np.asarray(self.settings.offset_gain, float)
            self.bias = np.array(
                [signal.lfilter([g[i]], [1.0, g[i] - 1.0], raw[:, i])[-1] for i in range(self.n_cv)]
            )
        self.u_prev = u_dev[-1].copy()

    def step(self, y_measured: FloatArray, setpoint: FloatArray) -> MPCStep:
        """One controller sample: absolute CVs and set-points in, absolute MVs out."""
        t0 = time.perf_counter()
        s = self.settings
        op = self.op
        y_dev = np.asarray(y_measured, float) - op.y0
        r_dev = np.asarray(setpoint, float) - op.y0
        raw = y_dev - self.ss.C @ self.x
        if s.offset == "bias":
            self.bias = raw
        else:
            self.bias = self.bias + np.asarray(s.offset_gain) * (raw - self.bias)
        xa = np.concatenate([self.x, self.u_prev])
        g = (
            self._Gx @ xa
            + self._Gd @ (self.bias - r_dev)
            + self._Gu @ (self.u_prev - self.u_target)
        )
        f = np.concatenate([self._f_slack, g * self.D[self.n_cv :]])
        # Constraint bounds for A_con zs (rows: MV at each block, CV upper, CV lower).
        ns = len(self.steps)
        lo_mv = ((op.u_min - op.u0 - self.u_prev) + self._zeros_mv).ravel()
        hi_mv = ((op.u_max - op.u0 - self.u_prev) + self._zeros_mv).ravel()
        free = (self._Fc @ xa).reshape(ns, self.n_cv) + self.bias
        hi_cv = (op.y_max - op.y0 - free).ravel()
        lo_cv = (op.y_min - op.y0 - free).ravel()
        lb = np.concatenate([lo_mv, self._neg_inf_cv, lo_cv])
        ub = np.concatenate([hi_mv, hi_cv, self._pos_inf_cv])
        # Unconstrained optimum (slack zero): the answer when it violates nothing.
        z = np.zeros(self.n_variables)
        z[self.n_cv :] = self._K @ f[self.n_cv :]
        Az = self.A_con @ z
        tol = 1e-9
        used = bool(np.any(Az > ub + tol) or np.any(Az < lb - tol))
        iterations = 0
        failed = False
        if used:
            try:
                res = self.backend.solve(f, lb, ub)
                z = res.z
                iterations = res.iterations
            except SolverError:
                # Keep controlling: the unconstrained move, clipped to the MV bounds below.
                failed = True
                self.solver_failures += 1
        zu = z * self.D
        du0 = zu[self.n_cv : self.n_cv + self.n_mv]
        u_dev = np.clip(self.u_prev + du0, op.u_min - op.u0, op.u_max - op.u0)
        # Advance the internal (open-loop) model with the applied move.
        self.x = self.ss.A @ self.x + self.ss.B @ u_dev
        self.u_prev = u_dev
        return MPCStep(
            u=u_dev + op.u0,
            solve_s=time.perf_counter() - t0,
            used_solver=used,
            iterations=iterations,
            slack=np.maximum(zu[: self.n_cv], 0.0),
            solver_failed=failed,
        )
