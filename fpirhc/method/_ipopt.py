"""The horizon NLP of :class:`fpirhc.method.horizon.HorizonProblem` written for CasADi + IPOPT (benchmark reference).

This is what a user who would not use fpirhc would do (do-mpc style): state the same optimisation problem
symbolically and hand it to IPOPT. Variables, constraints and objective are the ones of the horizon:

- variables ``w = [q_1(3..N), ..., q_D(3..N), F_1(1..K), ..., F_D(1..K)]`` (the first 2 D K entries of
  fpirhc's ``x``, same order);
- equality constraints ``c_j(i) = 0`` with ``c`` exactly :meth:`HorizonProblem.residuals` (order-2 forward
  differences minus the approximate model's ``q''``), stacked j-major like ``residuals(x).ravel()``;
- objective ``C + T + P`` exactly :meth:`HorizonProblem.cost` (log-tamed or bare power law).

The solver is built once per (model, costs, N, dt) with the plant state z0 and the nominal window as NLP
parameters, so repeated solves time IPOPT, not CasADi's symbolic construction.

Multiplier sign: CasADi's Lagrangian is ``f + lam_g^T g`` (stationarity ``grad f + J_g^T lam_g + lam_x = 0``),
so ``lambda = +lam_g`` is fpirhc's lambda in ``Psi = cost + sum lambda c``. :meth:`IpoptHorizon.grad_at_solution`
checks this numerically (it evaluates fpirhc's |grad Psi| with both signs and reports which is smaller).

The van der Pol chain (order 2, every paper scenario) and its third-order version with the lagged acceleration
(:class:`fpirhc.method.chains.ThirdOrderChain`) are supported: their responses are written below on CasADi
expressions; the first n points come from the state as :func:`fpirhc.method.horizon.fixed_matrix` gives them.
"""
from __future__ import annotations

import time

import numpy as np

try:  # optional: the [bench] extra
    import casadi as ca
except ImportError:  # pragma: no cover - exercised when casadi is absent
    ca = None

from .costs import PowerCost

__all__ = ["available", "casadi_version", "IpoptHorizon"]


def available() -> bool:
    """True if CasADi (with its bundled IPOPT) can be imported."""
    return ca is not None


def casadi_version() -> str | None:
    return None if ca is None else ca.__version__


def _cost_expr(cost: PowerCost, e):
    """``w log(1 + M |e/A|^alpha)`` (or ``w |e/A|^alpha``) on a CasADi expression.

    ``pow(fabs(.), alpha)`` keeps the derivative finite at e = 0 for alpha >= 1 (fabs' derivative is
    sign(e), 0 at 0, and alpha |u|^(alpha-1) is finite there), so the exact Hessian IPOPT uses is defined.
    """
    p = ca.power(ca.fabs(e / cost.A), cost.alpha)
    return cost.weight * (ca.log1p(cost.M * p) if cost.tamed else p)


def _vdp_response(params, q, v, F):
    """q'' of the van der Pol chain (fpirhc.method.plant.VanDerPolChain.response) on CasADi scalars (lists over j)."""
    D = len(params.m)
    force = []
    for j in range(D):
        y = q[j] - params.L0[j]
        force.append(-params.k[j] * y - params.b[j] * (y * y - params.a[j] ** 2) * v[j] + F[j])
    if D > 1 and params.k12 != 0.0:
        for j in range(D - 1):
            d = q[j + 1] - q[j] - params.L12
            # |d|^sigma sign(d): derivative sigma |d|^(sigma-1) is finite at d = 0 for sigma >= 1
            g = ca.sign(d) * ca.power(ca.fabs(d), params.sigma)
            force[j] = force[j] + params.k12 * g
            force[j + 1] = force[j + 1] - params.k12 * g
    return [force[j] / params.m[j] for j in range(D)]


def _response(model, z, F):
    """q^(n) of ``model`` on CasADi scalars, z the state rows [q, q', ...] (lists over j): the order-2 chain, or
    the lagged chain's ``(a(q, q', F) - q'') / tau``."""
    from .chains import LaggedChainParams

    if isinstance(model.params, LaggedChainParams):
        a = _vdp_response(model.params.chain, z[0], z[1], F)
        return [(a[j] - z[2][j]) / model.params.tau for j in range(len(a))]
    return _vdp_response(model.params, z[0], z[1], F)


class IpoptHorizon:
    """IPOPT solver for the horizon NLP of a given model, costs, N and dt (z0 and nominal are parameters).

    Parameters
    ----------
    model : fpirhc.method.plant.VanDerPolChain or fpirhc.method.chains.ThirdOrderChain
        The constraint model (``problem.plant``).
    costs : fpirhc.method.costs.HorizonCosts
    N : int, grid points.
    dt : float
    tol : float, IPOPT ``tol``.
    warm_start : bool
        Pass the initial multipliers (lambda = 0, as fpirhc starts) with ``warm_start_init_point=yes``;
        False lets IPOPT compute its own least-squares multiplier estimate.
    options : dict, extra IPOPT options (``{"max_iter": 500}``).
    """

    def __init__(self, model, costs, N: int, dt: float, tol: float = 1e-8, warm_start: bool = True,
                 options: dict | None = None, constraint=None):
        if ca is None:
            raise ImportError("casadi is not installed: pip install 'fpirhc[bench]'")
        from .chains import LaggedChainParams
        from .plant import VanDerPolParams

        n = getattr(model, "order", None)
        if not isinstance(getattr(model, "params", None), (VanDerPolParams, LaggedChainParams)) or \
                (n == 2) != isinstance(model.params, VanDerPolParams):
            raise NotImplementedError("IpoptHorizon supports the van der Pol chain and its lagged third-order version only")
        t0 = time.perf_counter()
        self.model, self.costs = model, costs
        self.N, self.dt = int(N), float(dt)
        self.n = n
        self.D = D = model.dof
        self.K = K = self.N - n
        self.n_var = 2 * D * K
        self.warm_start = warm_start
        w = ca.SX.sym("w", self.n_var)
        p = ca.SX.sym("p", n * D + self.N * D)  # z0 (n, D) row-major, nominal (N, D) row-major
        z0 = [[p[m * D + j] for j in range(D)] for m in range(n)]
        nom = [[p[n * D + s * D + j] for j in range(D)] for s in range(self.N)]
        q = [[w[j * K + i] for i in range(K)] for j in range(D)]
        F = [[w[D * K + j * K + i] for i in range(K)] for j in range(D)]
        # the constraint's stencils and weights, as HorizonProblem takes them (constraint.velocity, .scale)
        from .horizon import ConstraintSettings, constraint_stencils, constraint_weights, fixed_matrix

        # grid points: P(1+s) = sum_m C(s, m) dt^m z_m for s < n (for n = 2: q(t), q(t) + dt q'(t)), then the variables
        Cm = fixed_matrix(n, self.dt)
        P = [[sum((z0[m][j] if Cm[s, m] == 1.0 else Cm[s, m] * z0[m][j]) for m in range(n) if Cm[s, m] != 0.0)
              for j in range(D)] for s in range(n)] + [[q[j][i] for j in range(D)] for i in range(K)]
        constraint = ConstraintSettings() if constraint is None else constraint
        S, b = constraint_stencils(n, self.dt, constraint.velocity)
        wts = constraint_weights(model, constraint.scale, self.dt)
        before = [z0[0][j] - dt * z0[1][j] for j in range(D)]  # the point before the horizon: q(t) - dt q'(t)
        cons = [[None] * K for _ in range(D)]
        for i in range(K):
            prev = P[i - 1] if i > 0 else before
            z = [[sum(S[m, s] * P[i + s][j] for s in range(m + 1)) + (b[m] * prev[j] if b[m] else 0)
                  for j in range(D)] for m in range(n)]
            acc = [sum(S[n, s] * P[i + s][j] for s in range(n + 1)) for j in range(D)]
            r = _response(model, z, [F[j][i] for j in range(D)])
            for j in range(D):
                cons[j][i] = float(wts[j]) * (acc[j] - r[j])
        g = ca.vertcat(*[cons[j][i] for j in range(D) for i in range(K)])
        f = 0
        for j in range(D):
            for i in range(K):
                e = nom[i + n][j] - q[j][i]
                f = f + _cost_expr(costs.C if i < K - 1 else costs.T, e) + _cost_expr(costs.P, F[j][i])
        opts = {"ipopt.tol": tol, "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False}
        if warm_start:
            opts["ipopt.warm_start_init_point"] = "yes"
        for k, v in (options or {}).items():
            opts[k if "." in k else f"ipopt.{k}"] = v
        self.options = opts
        self.solver = ca.nlpsol("horizon", "ipopt", {"x": w, "p": p, "f": f, "g": g}, opts)
        self.cost_fn = ca.Function("cost", [w, p], [f])
        self.residual_fn = ca.Function("residuals", [w, p], [g])
        self.build_time = time.perf_counter() - t0

    def parameters(self, problem) -> np.ndarray:
        """NLP parameter vector of a HorizonProblem: z0 (q and q' rows) then the nominal window."""
        if problem.N != self.N or problem.D != self.D:
            raise ValueError(f"problem has N={problem.N}, D={problem.D}; solver built for N={self.N}, D={self.D}")
        return np.concatenate([np.asarray(problem.z0, float)[:self.n].ravel(), np.asarray(problem.nominal, float).ravel()])

    def solve(self, problem) -> dict:
        """Solve from fpirhc's initial guess (q = nominal, F = 0, lambda = 0); time only the solver call.

        Returns a dict with ``w`` (q, F), ``lam_g``, ``time`` (wall seconds of the call), ``status``
        (IPOPT's return status), ``success``, ``iterations`` and ``ipopt_time`` (IPOPT's own t_wall_total).
        """
        x0 = problem.initial_guess()[:self.n_var]
        args = dict(x0=x0, p=self.parameters(problem), lbg=0.0, ubg=0.0)  # c = 0: equalities
        if self.warm_start:
            args["lam_g0"] = np.zeros(self.D * self.K)
        t0 = time.perf_counter()
        out = self.solver(**args)
        elapsed = time.perf_counter() - t0
        st = self.solver.stats()
        return dict(w=np.asarray(out["x"], float).ravel(), lam_g=np.asarray(out["lam_g"], float).ravel(),
                    time=elapsed, status=str(st.get("return_status", "")), success=bool(st.get("success", False)),
                    iterations=int(st.get("iter_count", -1)), ipopt_time=float(st.get("t_wall_total", np.nan)))

    def grad_at_solution(self, problem, sol: dict) -> dict:
        """fpirhc's |grad Psi| at IPOPT's (q*, F*, lambda*), for lambda = +lam_g and -lam_g.

        Returns ``grad`` (the smaller), ``sign`` (+1 or -1, which gave it), ``grad_plus``, ``grad_minus``.
        The expected sign is +1 (CasADi's Lagrangian is f + lam_g^T g, fpirhc's Psi is cost + lambda^T c).
        """
        D, K = self.D, self.K
        q = sol["w"][:D * K].reshape(D, K)
        F = sol["w"][D * K:].reshape(D, K)
        lam = sol["lam_g"].reshape(D, K)
        with np.errstate(all="ignore"):
            gp = float(np.linalg.norm(problem.grad(problem.join(q, F, lam))))
            gm = float(np.linalg.norm(problem.grad(problem.join(q, F, -lam))))
        sign = -1 if (gm < gp or (not np.isfinite(gp) and np.isfinite(gm))) else 1
        return dict(grad=gp if sign == 1 else gm, sign=sign,
                    grad_plus=gp, grad_minus=gm, x=problem.join(q, F, sign * lam))
