"""Solving one horizon: drive grad Psi toward zero with one of three step rules (or the IPOPT reference).

- ``transpose`` (the paper as read): ``h = J^T grad Psi(x)``, ``x <- deform(x, h)``. Inversion-free; it
  moves each eigen-direction of J^T J at its own rate, which is the slowness the paper reports.
- ``newton`` (Fig. 1 applied to the optimisation, J the "approximate model"): desired response 0,
  ``h = grad Psi(x)``; the deformed target ``r_def`` starts at 0 and is deformed by ``h`` every step,
  then ``x <- x + lstsq(J, r_def - grad Psi(x))`` (undamped, minimum-norm where J is singular).
- ``lm``: Levenberg-Marquardt on ``grad Psi = 0``, a non-FPI reference: ``x <- x - (J^T J + mu I)^-1 J^T g``,
  a step accepted only if |grad Psi| drops (mu / 3), else rejected (mu * 4).
- ``shooting``: not in the paper; a converging solver on the same NLP. The constraints are eliminated
  (``q = rollout(F)``, lambda from the adjoint, :meth:`HorizonProblem.feasible_point`), leaving the reduced
  cost ``F -> cost(rollout(F), F)`` of D K unknowns; damped Newton on it, with (``hessian='fd'``) a forward-difference
  Hessian of the reduced gradient (the F block of grad Psi), made positive definite by a multiple of I
  where needed, and an Armijo backtracking line search on the reduced cost (a true merit function: every
  iterate is feasible). ``hessian='exact'`` (the default) takes the exact Hessian instead, through a Riccati
  recursion over the horizon (:mod:`fpirhc.method._riccati_kernels`, the stages' blocks from
  :mod:`fpirhc.method._hessian_kernels`: O(N) per Newton step, stages whose curvature block is not positive
  definite corrected in the same pass). It starts from the paper's F = 0 (so q = the model's free motion, not the
  nominal) and stops when |grad Psi| <= ``tol`` or after ``iterations`` Newton steps (``stop='stall'``: also when
  |grad Psi|, within 100 tol, has stalled at its round-off floor for :data:`STALL_STEPS` steps; status ``stalled``).
- ``ipopt``: not a step rule but the converged reference: the same NLP solved by CasADi + IPOPT
  (:mod:`fpirhc.method._ipopt`, optional ``casadi``), its multipliers as lambda; ``iterations`` is ignored.

J is a forward difference of the analytic gradient (``jacobian='exact'``: the analytic second derivatives,
not the paper's), re-estimated every ``jacobian_every`` steps (paper: 10), starting at step 0. A step that
produces a non-finite gradient is not taken: the solver stops with status ``nonfinite`` and returns the last
finite iterate.

The loops themselves are in :mod:`fpirhc.method._solver_kernels`, written once for every plant and compiled;
this module holds the settings, the statuses, the result record and the dispatch.
"""
from __future__ import annotations

import enum
import functools
import math
from dataclasses import dataclass

import numpy as np

from . import _solver_kernels as sk
from ._compile import Kernel, as_c
from .deformation import Deformation
from .horizon import HorizonProblem
from .jacobian import coloured_columns, jtj_eigenvalues
from .settings import CONVERGING_RULES, ITERATIVE_RULES, STEP_RULES, OptimizerSettings, constraint_conflict

__all__ = ["STEP_RULES", "ITERATIVE_RULES", "CONVERGING_RULES", "OptimizerSettings", "HorizonStatus", "HorizonSolution",
           "HorizonOptimizer", "HorizonSolver", "solve_horizon"]

_solve_rules = Kernel(sk.solve_rules)
_solve_shooting = Kernel(sk.solve_shooting)

ARMIJO_C1 = 1e-4
"""Sufficient-decrease constant of the shooting rule's backtracking line search."""
BACKTRACK = 0.5
"""Step-length factor per rejected trial of the line search."""
MIN_STEP = 1e-12
"""Smallest step length tried before the line search gives up (status ``not_converged``)."""
HESSIAN_SHIFT0 = 1e-10
"""First multiple of max |diag H| added to the shooting Hessian when it is not positive definite (then x10)."""
FLAT_SLOPE = 1e-12
"""When the predicted decrease |grad . d| is below FLAT_SLOPE (1 + |cost|), the reduced cost cannot resolve it
(round-off, near the optimum): the full Newton step is taken without a line search."""
EIGENVALUE_FLOOR = 1e-8
"""``hessian='exact'``: a stage's curvature block whose smallest Cholesky pivot^2 is below this times its largest
diagonal entry (or that is indefinite) has its eigenvalues mu replaced by max(|mu|, EIGENVALUE_FLOOR max |mu|)."""
SHOOTING_CONSTANTS = (EIGENVALUE_FLOOR, HESSIAN_SHIFT0, ARMIJO_C1, BACKTRACK, MIN_STEP, FLAT_SLOPE)
"""The shooting rule's constants in the order the compiled kernel takes them (then the stall rule's steps and the
indefinite rule's code, which :meth:`HorizonOptimizer.kernel_settings` appends from ``stop`` and ``indefinite``)."""
STALL_STEPS = 3
"""``stop='stall'``: the Newton steps within which |grad Psi| (<= 100 tol) must halve
(:data:`fpirhc.method._solver_kernels.STALL_FACTOR`), else the solve stops with status ``stalled``. Newton's
quadratic convergence halves it every step; a linear rate slower than 0.79 per step would be cut (not seen)."""


class HorizonStatus(str, enum.Enum):
    """How one horizon solve ended."""

    DONE = "done"
    """All requested steps were made."""
    NONFINITE = "nonfinite"
    """A step produced a non-finite gradient (overflow); the last finite iterate is returned."""
    SOLVER_FAILED = "solver_failed"
    """The reference solver (ipopt) did not report success; its last iterate is returned."""
    NOT_CONVERGED = "not_converged"
    """The shooting rule stopped above ``tol`` (iteration limit or failed line search); last iterate returned."""
    STALLED = "stalled"
    """The shooting rule with ``stop='stall'`` stopped above ``tol`` (but within 100 tol) because |grad Psi| stopped
    falling: its round-off floor. A success (the rule the settings chose ended the solve)."""


@dataclass
class HorizonSolution:
    """Outcome of one horizon solve."""

    x: np.ndarray
    """Final iterate."""
    grad_before: float
    """|grad Psi| at the initial guess."""
    grad_after: float
    """|grad Psi| at the final iterate."""
    iterations: int
    """Steps made."""
    residual_norm: float
    """|c| (constraint residuals) at the final iterate."""
    cost: float
    """C + T + P at the final iterate."""
    status: HorizonStatus = HorizonStatus.DONE
    jacobian: np.ndarray | None = None
    """Last Jacobian estimated (None if no step was made)."""
    eigenvalues: np.ndarray | None = None
    """Eigenvalues of J^T J of the last Jacobian (if recorded)."""
    grad_evals: int = 0
    """Gradient evaluations, counting each row of a batched Jacobian call."""
    message: str = ""

    @property
    def success(self) -> bool:
        return self.status is HorizonStatus.DONE or self.status is HorizonStatus.STALLED


class HorizonOptimizer:
    """Solves :class:`~fpirhc.method.horizon.HorizonProblem` instances with one step rule."""

    def __init__(self, settings: OptimizerSettings = OptimizerSettings()):
        self.settings = settings
        self.deformation = d = Deformation("tanh", settings.A, settings.D, sign=settings.sign)
        self.deform_constants = (int(d.code), float(d.A), float(d.D), float(d.x_star), float(d.sign), float(d.eps))
        """The deformation as the compiled step rules take it."""

    def solve(self, problem: HorizonProblem, x0=None) -> HorizonSolution:
        """Run the step rule from ``x0`` (default: the problem's initial guess).

        Overflow is an expected outcome of the undamped rules: it is caught (status ``nonfinite``),
        so floating-point warnings are silenced here.
        """
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            if self.settings.rule == "ipopt":
                return self._solve_ipopt(problem)
            if self.settings.rule == "shooting":
                return self._solve_shooting(problem, x0)
            return self._solve_rule(problem, x0)

    def kernel_settings(self, D: int, K: int, band: int) -> tuple:
        """The settings as the compiled solvers take them, for D degrees of freedom, K active points and a
        Jacobian coupling ``band`` time indices: (iterations, jacobian_every, dx, exact J, the deformation, lm_mu,
        colour, pattern, ncol, blocks, nblocks, record, tol, exact Hessian, hessian_step, shooting constants, the
        stall rule's steps (0: ``stop='tol'``) and the indefinite rule (0: ``indefinite='convex'``, 1: 'shift')).
        Made once per (D, K, band) and kept (the settings are frozen)."""
        cache = self.__dict__.setdefault("_settings_by_shape", {})
        key = (D, K, band)
        if key not in cache:
            cache[key] = self._kernel_settings(D, K, band)
        return cache[key]

    def _kernel_settings(self, D, K, band):
        s = self.settings
        colour, pattern, ncol = coloured_columns(D, K, band, s.jacobian)
        blocks, nblocks = _blocks(D, K, s.block)
        return (int(s.iterations), int(s.jacobian_every), float(s.dx), s.jacobian == "exact", self.deform_constants,
                float(s.lm_mu), colour, pattern, int(ncol), blocks, nblocks, bool(s.record_eigenvalues), float(s.tol),
                s.hessian == "exact", float(s.hessian_step),
                SHOOTING_CONSTANTS + (int(STALL_STEPS if s.stop == "stall" else 0), int(s.indefinite == "shift")))

    def _solve_rule(self, problem: HorizonProblem, x0) -> HorizonSolution:
        s = self.settings
        it, je, dx, exact_J, deform, lm_mu, colour, pattern, ncol, blocks, nblocks, record = \
            self.kernel_settings(problem.D, problem.K, problem.band)[:12]
        x0 = as_c(problem.initial_guess() if x0 is None else x0)
        x, g, gnorm0, gnorm, done, status, J, have_J, evals, eig, cost, rnorm = _solve_rules(
            problem.H, problem.plant.second, x0, sk.RULE_CODES[s.rule], it, je, dx, exact_J, deform, lm_mu, colour,
            pattern, ncol, blocks, nblocks, record)
        return self._solution(problem, x, g, gnorm0, gnorm, done,
                              HorizonStatus.NONFINITE if status else HorizonStatus.DONE, J if have_J else None, evals,
                              eig=eig if (have_J and record) else None, cost=cost, rnorm=rnorm)

    def _solve_ipopt(self, problem: HorizonProblem) -> HorizonSolution:
        """The horizon solved to convergence by IPOPT (one solver per model, costs, N and dt, reused)."""
        from ._ipopt import IpoptHorizon

        key = (problem.plant.params, problem.costs, problem.N, problem.dt, problem.constraint)
        cache = self.__dict__.setdefault("_ipopt", {})
        if key not in cache:
            # IPOPT's own least-squares multiplier estimate: starting it from lambda = 0 fails at N = 10
            cache[key] = IpoptHorizon(problem.plant, problem.costs, problem.N, problem.dt, warm_start=False,
                                      constraint=problem.constraint)
        ip = cache[key]
        x0 = problem.initial_guess()
        g0 = problem.grad(x0)
        sol = ip.solve(problem)
        D, K = problem.D, problem.K
        x = problem.join(sol["w"][:D * K].reshape(D, K), sol["w"][D * K:].reshape(D, K), sol["lam_g"].reshape(D, K))
        g = problem.grad(x)
        J, ne = self._final_jacobian(problem, x, g)
        status = HorizonStatus.DONE if sol["success"] else HorizonStatus.SOLVER_FAILED
        out = self._solution(problem, x, g, _norm(g0), _norm(g), sol["iterations"], status, J, 2 + ne)
        if not sol["success"]:
            out.message = f"IPOPT: {sol['status']}"
        return out

    def _final_jacobian(self, problem, x, g):
        """(J at x, evaluations) for the eigenvalue record of the converging rules, or (None, 0)."""
        if not self.settings.record_eigenvalues:
            return None, 0
        return problem.jacobian(x, self.settings.dx, mode=self.settings.jacobian, g=g)

    def _solve_shooting(self, problem: HorizonProblem, x0) -> HorizonSolution:
        """Damped Newton on the reduced cost in F (see the module docstring)."""
        s = self.settings
        if constraint_conflict(s, problem.constraint):
            raise ValueError(constraint_conflict(s, problem.constraint))
        start = as_c(problem.initial_guess() if x0 is None else x0)
        it, _, dx, exact_J, _, _, colour, pattern, ncol, _, _, record, tol, exact_H, hstep, constants = \
            self.kernel_settings(problem.D, problem.K, problem.band)
        x, g, gnorm0, gnorm, done, code, evals, J, have_J, eig, cost, rnorm = _solve_shooting(
            problem.H, problem.plant.second, start, it, tol, exact_H, hstep, record, dx, exact_J, colour, pattern,
            ncol, *constants)
        status = _STATUSES[code]
        message = ("", f"non-finite gradient or Hessian at Newton step {done}",
                   f"|grad Psi| > tol={s.tol:g} after {s.iterations} Newton steps",
                   f"line search failed at Newton step {done}",
                   f"|grad Psi| = {gnorm:.3g} > tol={s.tol:g} stalled (optimizer.stop=stall: not halved in "
                   f"{STALL_STEPS} Newton steps) after {done} Newton steps")[code]
        out = self._solution(problem, x, g, gnorm0, gnorm, done, status, J if have_J else None, evals,
                             eig=eig if have_J else None, cost=cost, rnorm=rnorm)
        out.message = message
        return out

    def _solution(self, problem, x, g, gnorm0, gnorm, done, status, J, evals, eig=None, cost=None,
                  rnorm=None) -> HorizonSolution:
        """The record of one solve; ``eig``, ``cost``, ``rnorm`` when the compiled solver computed them already."""
        if eig is None and J is not None and self.settings.record_eigenvalues:
            eig = jtj_eigenvalues(J)
        message = f"non-finite gradient at step {done}" if status is HorizonStatus.NONFINITE else ""
        return HorizonSolution(
            x=x, grad_before=gnorm0, grad_after=gnorm, iterations=done,
            residual_norm=_norm(problem.split(g)[2]) if rnorm is None else rnorm,  # the lambda block of grad Psi is c
            cost=float(problem.cost(x)) if cost is None else cost, status=status, jacobian=J, eigenvalues=eig,
            grad_evals=evals, message=message)


@functools.lru_cache(maxsize=64)
def _blocks(D: int, K: int, scope: str) -> tuple[np.ndarray, int]:
    """(block of each of the 3 D K variables, number of blocks) for the bounded step's scope."""
    m = np.arange(3 * D * K)
    ids = {"all": np.zeros_like(m), "qFl": m // (D * K), "dof": m // K, "element": m}[scope]
    return np.ascontiguousarray(ids, dtype=np.int64), int(ids.max()) + 1


def _norm(v) -> float:
    """Euclidean norm of a flat array (inf or nan when any entry is)."""
    v = np.ravel(v)
    return math.sqrt(float(v @ v))


@functools.lru_cache(maxsize=32)
def _optimizer(settings: OptimizerSettings) -> HorizonOptimizer:
    """One optimizer per settings value: its deformation's fixed point (~50 us) is found once, not per solve."""
    return HorizonOptimizer(settings)


def solve_horizon(problem: HorizonProblem, settings: OptimizerSettings = OptimizerSettings(), x0=None) -> HorizonSolution:
    """Solve one horizon (wrapper of :class:`HorizonOptimizer`, one per settings value, kept)."""
    return _optimizer(settings).solve(problem, x0)


_STATUSES = (HorizonStatus.DONE, HorizonStatus.NONFINITE, HorizonStatus.NOT_CONVERGED, HorizonStatus.NOT_CONVERGED,
             HorizonStatus.STALLED)
"""The shooting kernel's status codes as :class:`HorizonStatus`."""
SOLVER_SETTINGS = OptimizerSettings(rule="shooting", iterations=100, record_eigenvalues=False)
""":class:`HorizonSolver`'s default: the shooting Newton to the default tol, no J^T J eigenvalue record."""


class HorizonSolver:
    """The thin call path: one horizon shape (plant, costs, N, dt, constraint) solved again and again from Python,
    for a user who solves horizons in a loop of their own.

    Built once (the problem's arrays, the compiled solver's settings); :meth:`solve` then writes the state and
    nominal window into the problem in place (:meth:`HorizonProblem.reset`) and calls the compiled shooting
    solver with everything else prepared, so a solve costs the kernel plus a few microseconds (bench key
    ``horizon_call_overhead_us``). :meth:`step` is one Newton step from a given iterate: an SQP_RTI-like real-time
    iteration (warm-started from the previous horizon's solution, one step per sample). The results are
    :func:`solve_horizon`'s bit for bit (the same kernel and arguments). Only ``rule='shooting'``.
    """

    def __init__(self, plant, costs, N: int, dt: float, settings: OptimizerSettings = SOLVER_SETTINGS,
                 constraint=None):
        from .horizon import ConstraintSettings

        if settings.rule != "shooting":
            raise ValueError(f"HorizonSolver solves with rule='shooting', not {settings.rule!r}")
        constraint = ConstraintSettings() if constraint is None else constraint
        if constraint_conflict(settings, constraint):
            raise ValueError(constraint_conflict(settings, constraint))
        n, D = plant.order, plant.dof
        self.problem = p = HorizonProblem(plant, np.zeros((n, D)), np.zeros((int(N), D)), dt, costs, constraint)
        p.reset(p.z0, p.nominal)  # own arrays from here on
        self.settings = settings
        it, _, dx, exact_J, _, _, colour, pattern, ncol, _, _, record, tol, exact_H, hstep, constants = \
            _optimizer(settings).kernel_settings(D, p.K, p.band)
        self.iterations = it
        self._tail = (tol, exact_H, hstep, record, dx, exact_J, colour, pattern, ncol) + tuple(constants)
        self._guess = np.zeros(p.nx)
        self._guess_q = self._guess[:D * p.K].reshape(D, p.K)  # q = nominal, F = lambda = 0

    def solve(self, z0, nominal, x0=None, iterations: int | None = None) -> HorizonSolution:
        """Solve the horizon at state z0 (n, D) and nominal window (N, D) from ``x0`` (default the problem's initial
        guess: q = nominal, F = lambda = 0), at most ``iterations`` Newton steps (default the settings')."""
        p = self.problem
        p.reset(z0, nominal)
        if x0 is None:
            self._guess_q[...] = p.nominal[p.n:].T
            x0 = self._guess
        x, g, gnorm0, gnorm, done, code, evals, J, have_J, eig, cost, rnorm = _solve_shooting(
            p.H, p.plant.second, as_c(x0), self.iterations if iterations is None else int(iterations), *self._tail)
        return HorizonSolution(x=x, grad_before=gnorm0, grad_after=gnorm, iterations=done, residual_norm=rnorm,
                               cost=cost, status=_STATUSES[code], jacobian=J if have_J else None,
                               eigenvalues=eig if have_J else None, grad_evals=evals,
                               message="" if code == 0 else f"shooting status {code} after {done} Newton steps")

    def step(self, z0, nominal, x0) -> HorizonSolution:
        """One Newton step from ``x0`` (the previous solution, shifted or not): the real-time iteration."""
        return self.solve(z0, nominal, x0, iterations=1)
