"""The horizon step rules (transpose, newton, lm) and the shooting Newton solver as plain numpy loops."""
import math

import numpy as np

from fpirhc.method.jacobian import coloring
from fpirhc.method.optimizer import ARMIJO_C1, BACKTRACK, FLAT_SLOPE, HESSIAN_SHIFT0, MIN_STEP

from .horizon import forward_difference


def scalar_map(kind, D):
    if kind == "tanh":
        return lambda x: math.atanh(math.tanh(x + D) / 2.0)
    return lambda x: x / 2.0 + D


def fixed_point(F, x=0.0):
    for _ in range(10_000):
        xn = F(x)
        if abs(xn - x) <= 1e-15 * max(1.0, abs(xn)):
            return xn
        x = xn
    raise RuntimeError("no fixed point")


class Deformation:
    """u -> u + sign [F(x* + A |h|) - x*] h / (|h| + eps)."""

    def __init__(self, kind, A, D, sign=-1.0, eps=1e-10):
        self.F = scalar_map(kind, D)
        self.x_star = fixed_point(self.F)
        self.A, self.sign, self.eps = A, sign, eps

    def step(self, u, h):
        h = np.asarray(h, float)
        nh = math.sqrt(float(h.ravel() @ h.ravel()))
        return np.asarray(u, float) + self.sign * ((self.F(self.x_star + self.A * nh) - self.x_star)
                                                   / (nh + self.eps)) * h


def _norm(v):
    v = np.ravel(v)
    return math.sqrt(float(v @ v))


def jacobian(hp, x, s):
    """The Jacobian of grad Psi as the settings' mode asks ('full', 'coloured' or 'auto')."""
    colouring = coloring(hp.D, hp.K, hp.n)
    ncol = int(colouring[0].max()) + 1
    if s.jacobian == "full" or (s.jacobian == "auto" and ncol >= hp.nx):
        return forward_difference(hp.grad, x, s.dx)
    return forward_difference(hp.grad, x, s.dx, colouring)


def solve_rule(hp, s):
    """transpose / newton / lm / gradient / newton_bounded (one bounded step on the whole vector) from the
    paper's start: dict(x, grad_before, grad_after, iterations, status, J, evals)."""
    de = Deformation("tanh", s.A, s.D, s.sign)
    x = hp.initial_guess()
    g = hp.grad(x)
    gnorm0 = gnorm = _norm(g)
    evals, J, r_def, mu, status, done = 1, None, np.zeros_like(x), None, "done", 0
    for it in range(s.iterations):
        if it % s.jacobian_every == 0 and s.rule != "gradient":
            J, ne = jacobian(hp, x, s)
            evals += ne
            if s.rule == "lm":
                JtJ = J.T @ J
                if mu is None:
                    mu = s.lm_mu * max(float(np.max(np.diag(JtJ))), 1.0)
        if s.rule == "transpose":
            x_new = de.step(x, J.T @ g)
        elif s.rule == "gradient":
            x_new = de.step(x, g)
        elif s.rule == "newton_bounded":
            x_new = de.step(x, np.linalg.lstsq(J, g, rcond=None)[0])
        elif s.rule == "newton":
            r_def = de.step(r_def, g)
            x_new = x + np.linalg.lstsq(J, r_def - g, rcond=None)[0]
        else:
            x_new = x - np.linalg.solve(JtJ + mu * np.eye(x.size), J.T @ g)
        g_new = hp.grad(x_new)
        evals += 1
        done = it + 1
        gnorm_new = _norm(g_new)
        if not math.isfinite(gnorm_new):
            status = "nonfinite"
            break
        if s.rule == "lm":
            if gnorm_new < gnorm:
                mu /= 3.0
            else:
                mu *= 4.0
                continue
        x, g, gnorm = x_new, g_new, gnorm_new
    return dict(x=x, grad_before=gnorm0, grad_after=gnorm, iterations=done, status=status, J=J, evals=evals)


def _newton_direction(H, g):
    tau = 0.0
    scale = max(float(np.max(np.abs(np.diag(H)))), np.finfo(float).tiny)
    while True:
        try:
            L = np.linalg.cholesky(H + tau * np.eye(len(g)))
            break
        except np.linalg.LinAlgError:
            tau = max(10.0 * tau, HESSIAN_SHIFT0 * scale)
    return np.linalg.solve(L.T, np.linalg.solve(L, -g))


def _line_search(hp, F, d, slope):
    if not slope < 0:
        return None
    phi0 = float(hp.reduced_cost(F))
    if -slope <= FLAT_SLOPE * (1.0 + abs(phi0)):
        return 1.0
    a = 1.0
    while a >= MIN_STEP:
        if float(hp.reduced_cost(F + a * d)) <= phi0 + ARMIJO_C1 * a * slope:
            return a
        a *= BACKTRACK
    return None


def solve_shooting(hp, s):
    """Damped Newton on the reduced cost in F from F = 0: dict(x, grad_after, iterations, status, evals)."""
    D, K = hp.D, hp.K
    m = D * K
    F = np.zeros((D, K))
    status, evals, done = "not_converged", 1, 0
    while True:
        x = hp.feasible_point(F)
        F = hp.split(x)[1]
        g = hp.grad(x)
        evals += 2
        gnorm = _norm(g)
        if not math.isfinite(gnorm):
            status = "nonfinite"
            break
        if gnorm <= s.tol:
            status = "done"
            break
        if done == s.iterations:
            break
        f = F.ravel()
        h = (f + s.hessian_step * np.maximum(1.0, np.abs(f))) - f
        FB = np.concatenate([f[None], f + np.diag(h)]).reshape(m + 1, D, K)
        GF = hp.split(hp.grad(hp.feasible_point(FB, polish=False)))[1].reshape(m + 1, m)
        evals += m + 1
        H = ((GF[1:] - GF[0]) / h[:, None]).T
        H = 0.5 * (H + H.T)
        if not np.all(np.isfinite(H)):
            status = "nonfinite"
            break
        gF = hp.split(g)[1].ravel()
        d = _newton_direction(H, gF)
        a = _line_search(hp, F, d.reshape(D, K), float(gF @ d))
        if a is None:
            break
        F = F + a * d.reshape(D, K)
        done += 1
    return dict(x=x, grad_after=gnorm, iterations=done, status=status, evals=evals)
