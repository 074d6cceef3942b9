"""One small interface to the dense QP the MPC solves, with OSQP and DAQP back ends.

The problem is ``min 0.5 z'Hz + f'z  s.t.  lb <= A z <= ub`` plus simple bounds on the
first ``n_bounded`` variables. ``H`` and ``A`` are fixed when the controller is built
(:meth:`QPBackend.setup`); only ``f``, ``lb`` and ``ub`` change per step
(:meth:`QPBackend.solve`). A model change builds a new back end.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from monitor.errors import SolverError

__all__ = ["BACKENDS", "DaqpBackend", "OsqpBackend", "QPBackend", "QPResult", "make_backend"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class QPResult:
    """Solution of one QP: the minimiser, iterations spent and the active rows."""

    z: FloatArray
    iterations: int
    n_active: int


class QPBackend(ABC):
    """A QP back end that is set up once and then solved with new vectors."""

    name: str = "?"

    def __init__(self, tolerance: float = 1e-8) -> None:
        self.tolerance = tolerance

    @abstractmethod
    def setup(
        self,
        H: FloatArray,
        A: FloatArray,
        bound_lower: FloatArray,
        bound_upper: FloatArray,
    ) -> None:
        """Fix the Hessian, constraint matrix and the simple bounds of the first variables."""

    @abstractmethod
    def solve(self, f: FloatArray, lb: FloatArray, ub: FloatArray) -> QPResult:
        """Solve for a new linear term and constraint bounds."""


class DaqpBackend(QPBackend):
    """DAQP: a dense dual active-set solver built for small MPC problems.

    One ``daqp.Model`` workspace is allocated at setup; each step updates ``f`` and
    the bounds and warm-starts from the previous active set.
    """

    name = "daqp"

    def setup(self, H, A, bound_lower, bound_upper):  # type: ignore[no-untyped-def]
        import daqp

        self._nb = len(bound_lower)
        self._bl = np.asarray(bound_lower, dtype=float)
        self._bu = np.asarray(bound_upper, dtype=float)
        self._model = daqp.Model()
        m = self._nb + A.shape[0]
        self._H = np.ascontiguousarray(H, dtype=float)
        self._A = np.ascontiguousarray(A, dtype=float)
        upper = np.concatenate([self._bu, np.full(A.shape[0], 1e30)])
        lower = np.concatenate([self._bl, np.full(A.shape[0], -1e30)])
        self._upper = upper
        self._lower = lower
        self._sense = np.zeros(m, dtype=np.int32)
        exitflag, _ = self._model.setup(
            self._H, np.zeros(H.shape[0]), self._A, upper, lower, self._sense
        )
        if exitflag < 0:
            raise SolverError(f"DAQP setup failed (exitflag {exitflag})")
        self._model.settings = {"primal_tol": self.tolerance}

    def solve(self, f, lb, ub):  # type: ignore[no-untyped-def]
        self._upper[self._nb :] = ub
        self._lower[self._nb :] = lb
        self._model.update(f=np.asarray(f, dtype=float), bupper=self._upper, blower=self._lower)
        z, _fval, exitflag, info = self._model.solve()
        if exitflag < 1:
            raise SolverError(f"DAQP returned exitflag {exitflag}")
        lam = np.asarray(info["lam"])
        return QPResult(
            np.array(z, dtype=float), int(info["iterations"]), int(np.count_nonzero(lam))
        )


class OsqpBackend(QPBackend):
    """OSQP: an ADMM solver, the back end named by the product's owner.

    ADMM converges slowly on this Hessian (condition about 1e9 even Jacobi-scaled), so
    the problem is handed to OSQP in whitened coordinates ``w = L' z`` with
    ``H = L L'``: the cost becomes ``0.5 |w|^2 + (L^-1 f)' w`` and the constraints
    ``A L^-T w``; the simple bounds become rows. Warm starting and solution polishing
    are on, so its moves match an active-set solver's.
    """

    name = "osqp"

    def setup(self, H, A, bound_lower, bound_upper):  # type: ignore[no-untyped-def]
        import osqp
        from scipy import linalg, sparse

        n = H.shape[0]
        self._nb = len(bound_lower)
        self._L = linalg.cholesky(H, lower=True)
        rows = np.vstack([np.eye(self._nb, n), A])
        # A L^-T, computed as (L^-1 A')'.
        M = linalg.solve_triangular(self._L, rows.T, lower=True).T
        self._l = np.concatenate([bound_lower, np.full(A.shape[0], -np.inf)])
        self._u = np.concatenate([bound_upper, np.full(A.shape[0], np.inf)])
        self._solver = osqp.OSQP()
        self._solver.setup(
            P=sparse.eye(n, format="csc"),
            q=np.zeros(n),
            A=sparse.csc_matrix(M),
            l=self._l,
            u=self._u,
            eps_abs=self.tolerance,
            eps_rel=self.tolerance,
            max_iter=50000,
            adaptive_rho_interval=25,  # deterministic (the default adapts on wall time)
            eps_prim_inf=1e-12,  # the QP is always feasible (soft CV bounds): never give up early
            eps_dual_inf=1e-12,
            polishing=True,
            warm_starting=True,
            verbose=False,
        )

    def solve(self, f, lb, ub):  # type: ignore[no-untyped-def]
        from scipy import linalg

        self._l[self._nb :] = lb
        self._u[self._nb :] = ub
        q = linalg.solve_triangular(self._L, np.asarray(f, dtype=float), lower=True)
        self._solver.update(q=q, l=self._l, u=self._u)
        res = self._solver.solve(raise_error=False)
        status = str(res.info.status).lower()
        if (
            status not in ("solved", "solved inaccurate")
            or res.x is None
            or not np.all(np.isfinite(res.x))
        ):
            raise SolverError(f"OSQP status {res.info.status}")
        z = linalg.solve_triangular(self._L.T, np.asarray(res.x), lower=False)
        y = np.asarray(res.y)
        return QPResult(z, int(res.info.iter), int(np.count_nonzero(np.abs(y) > 1e-9)))


BACKENDS: dict[str, type[QPBackend]] = {"daqp": DaqpBackend, "osqp": OsqpBackend}


def make_backend(name: str, tolerance: float = 1e-8) -> QPBackend:
    """A fresh back end by name (``"daqp"`` or ``"osqp"``) with its feasibility tolerance."""
    try:
        return BACKENDS[name](tolerance)
    except KeyError:
        raise ValueError(
            f"unknown QP back end {name!r}; choose from {', '.join(BACKENDS)}"
        ) from None
