"""FATROP beside fpirhc (issue 26): the horizon posed as an OCP (:mod:`fpirhc.bench.ocp_form`) for CasADi's
``nlpsol(..., "fatrop", ...)`` plugin (shipped with the bench's CasADi), with its structure detected.

The NLP's variables are ordered stage by stage, ``x_0, u_0, x_1, u_1, ..., x_K`` and its constraints are
``x_0 - z0 = 0`` (stage 0's path equality) then the gap-closing ``x_{k+1} - f(x_k, u_k) = 0``: the form of
``structure_detection='auto'``, so FATROP's Riccati-based linear solver sees the OCP's stages. FATROP is an
interior-point method (as IPOPT) with the exact Lagrangian Hessian; ``tol`` 1e-8 as IPOPT's reference.
"""
from __future__ import annotations

import time

import numpy as np

from ..method import _ipopt
from . import ocp_form

__all__ = ["available", "FatropHorizon", "FATROP_TOL"]

FATROP_TOL = 1e-8
"""FATROP's ``tol`` (as IPOPT's reference)."""


def available() -> bool:
    """True if CasADi has the FATROP plugin."""
    if not _ipopt.available():
        return False
    try:
        return bool(_ipopt.ca.has_nlpsol("fatrop"))
    except Exception:  # noqa: BLE001 - an old CasADi without has_nlpsol or the plugin
        return False


class FatropHorizon:
    """The horizon NLP of a model, costs, N and dt for FATROP (state z0 and nominal window as parameters)."""

    def __init__(self, model, costs, N: int, dt: float, tol: float = FATROP_TOL, options: dict | None = None):
        if not available():
            raise ImportError("CasADi with the FATROP plugin is not installed: pip install 'fpirhc[bench]'")
        if getattr(model, "order", None) != 2 or not hasattr(model, "params"):
            raise NotImplementedError("FatropHorizon supports the order-2 van der Pol chain only")
        ca = _ipopt.ca
        t0 = time.perf_counter()
        self.N, self.dt, self.D, self.K = int(N), float(dt), model.dof, int(N) - 2
        D, K, dt = self.D, self.K, self.dt
        nx = 2 * D
        X = [ca.SX.sym(f"x{k}", nx) for k in range(K + 1)]
        U = [ca.SX.sym(f"u{k}", D) for k in range(K)]
        z0 = ca.SX.sym("z0", nx)
        Ps = [ca.SX.sym(f"p{k}", D + 1) for k in range(K)]
        Pt = ca.SX.sym("pt", 2 * D)
        w = []
        for k in range(K):
            w += [X[k], U[k]]
        w.append(X[K])
        g = [X[0] - z0] + [X[k + 1] - ocp_form.dynamics(model.params, dt, X[k], U[k], D) for k in range(K)]
        f = sum(ocp_form.stage_cost(costs, X[k], U[k], Ps[k], D) for k in range(K)) \
            + ocp_form.terminal_cost(costs, dt, X[K], Pt, D)
        self.n_var = (K + 1) * nx + K * D
        self.n_con = (K + 1) * nx
        opts = {"structure_detection": "auto", "expand": True, "print_time": False, "debug": False,
                "equality": [True] * self.n_con,
                "fatrop": {"tol": float(tol), "print_level": 0}}
        for k, v in (options or {}).items():
            if k in opts and isinstance(opts[k], dict):
                opts[k] = dict(opts[k], **v)
            else:
                opts[k] = v
        self.options = opts
        self.solver = ca.nlpsol("horizon_fatrop", "fatrop",
                                {"x": ca.vertcat(*w), "p": ca.vertcat(z0, *Ps, Pt), "f": f, "g": ca.vertcat(*g)}, opts)
        self.build_time = time.perf_counter() - t0

    def parameters(self, z0, nominal) -> np.ndarray:
        Ps, Pt = ocp_form.stage_parameters(nominal, self.D)
        return np.concatenate([np.asarray(z0, float)[:2].ravel(), Ps.ravel(), Pt])

    def start(self, z0, nominal, F=None) -> np.ndarray:
        """The NLP's start vector: fpirhc's initial guess (q = nominal, F = 0), or the states of forces F (D, K)
        (a warm start: the caller passes the rolled-out points' states)."""
        S = ocp_form.initial_states(z0, nominal, self.dt)
        U = np.zeros((self.K, self.D)) if F is None else np.asarray(F, float).T
        parts = []
        for k in range(self.K):
            parts += [S[k], U[k]]
        parts.append(S[self.K])
        return np.concatenate(parts)

    def solve(self, z0, nominal, w0=None) -> dict:
        """One FATROP solve from ``w0`` (default :meth:`start`); ``time`` is the solver call's wall time."""
        w0 = self.start(z0, nominal) if w0 is None else w0
        args = dict(x0=w0, p=self.parameters(z0, nominal), lbg=0.0, ubg=0.0)
        t0 = time.perf_counter()
        out = self.solver(**args)
        elapsed = time.perf_counter() - t0
        st = self.solver.stats()
        w = np.asarray(out["x"], float).ravel()
        status = str(st.get("unified_return_status", st.get("return_status", "")))
        return dict(w=w, F=self.forces(w), time=elapsed, status=status,
                    success=bool(st.get("success", False)), iterations=int(st.get("iter_count", -1)),
                    own_time=(st.get("fatrop") or {}).get("time_total"))

    def forces(self, w) -> np.ndarray:
        """fpirhc's forces (D, K) from a solution vector."""
        nx, D = 2 * self.D, self.D
        step = nx + D
        return np.array([w[k * step + nx:k * step + nx + D] for k in range(self.K)]).T
