"""One horizon by vectorised numpy: layout, residuals, Psi, grad Psi, rollout, adjoint, Jacobian."""
from math import comb

import numpy as np

from . import plant as P


def cost_value(c, e):
    """PowerCost ``c`` at e: w log(1 + M |e/A|^alpha) (tamed) or w |e/A|^alpha."""
    p = np.abs(np.asarray(e) / c.A) ** c.alpha
    return c.weight * (np.log1p(c.M * p) if c.tamed else p)


def cost_derivative(c, e):
    e = np.asarray(e)
    u = np.abs(e) / c.A
    d = c.alpha * u ** (c.alpha - 1.0) * np.sign(e) / c.A
    if c.tamed:
        d = d * c.M / (1.0 + c.M * u ** c.alpha)
    return c.weight * d


def stencils(n, dt):
    """Forward-difference weights S[m, s]: Delta^m q(i) / dt^m = sum_s S[m, s] q(i+s)."""
    S = np.zeros((n + 1, n + 1))
    for m in range(n + 1):
        for s in range(m + 1):
            S[m, s] = (-1) ** (m - s) * comb(m, s) / dt ** m
    return S


class Horizon:
    """The horizon problem of fpirhc.method.horizon.HorizonProblem, every method batched over leading axes."""

    def __init__(self, plant, z0, nominal, dt, costs):
        self.plant, self.costs, self.dt = plant, costs, float(dt)
        self.n = n = plant.order
        self.D = D = plant.dof
        self.nominal = np.asarray(nominal, float)
        self.N = N = self.nominal.shape[0]
        self.K = K = N - n
        self.nx = 3 * D * K
        self.S = stencils(n, self.dt)
        self.z0 = z0 = np.asarray(z0, float).reshape(n, D)
        Cm = np.array([[comb(s, m) * dt ** m if m <= s else 0.0 for m in range(n)] for s in range(n)])
        self.fixed = Cm @ z0
        self._window = np.arange(K)[:, None] + np.arange(n + 1)[None, :]

    def split(self, x):
        x = np.asarray(x, float)
        D, K = self.D, self.K
        s = x.shape[:-1]
        return (x[..., :D * K].reshape(s + (D, K)), x[..., D * K:2 * D * K].reshape(s + (D, K)),
                x[..., 2 * D * K:].reshape(s + (D, K)))

    def join(self, q, F, lam):
        q, F, lam = np.broadcast_arrays(*(np.asarray(a, float) for a in (q, F, lam)))
        s = q.shape[:-2]
        return np.concatenate([q.reshape(s + (-1,)), F.reshape(s + (-1,)), lam.reshape(s + (-1,))], axis=-1)

    def points(self, x):
        q = np.swapaxes(self.split(x)[0], -1, -2)
        if q.ndim == 2:
            return np.concatenate([self.fixed, q])
        return np.concatenate([np.broadcast_to(self.fixed, q.shape[:-2] + self.fixed.shape), q], axis=-2)

    def initial_guess(self):
        return np.concatenate([self.nominal[self.n:].T.ravel(), np.zeros(2 * self.D * self.K)])

    def differences(self, P_):
        return np.einsum("ms,...ksd->...kmd", self.S, P_[..., self._window, :])

    def _stencil_state(self, P_):
        d = self.differences(P_)
        return d[..., :self.n, :], d[..., self.n, :]

    def residuals(self, x):
        _, F, _ = self.split(x)
        z, dn = self._stencil_state(self.points(x))
        return np.swapaxes(dn - P.response(self.plant, z, np.swapaxes(F, -1, -2)), -1, -2)

    def cost(self, x):
        q, F, _ = self.split(x)
        e = self.nominal[self.n:].T - q
        c = self.costs
        return (cost_value(c.C, e[..., :-1]).sum((-1, -2)) + cost_value(c.T, e[..., -1]).sum(-1)
                + cost_value(c.P, F).sum((-1, -2)))

    def psi(self, x):
        return self.cost(x) + (self.split(x)[2] * self.residuals(x)).sum((-1, -2))

    def grad(self, x):
        x = np.asarray(x, float)
        q, F, lam = self.split(x)
        n, K = self.n, self.K
        P_ = self.points(x)
        z, dn = self._stencil_state(P_)
        Ft, lt = np.swapaxes(F, -1, -2), np.swapaxes(lam, -1, -2)
        r = P.response(self.plant, z, Ft)
        dr_dz, dr_dF = P.partials(self.plant, z, Ft)
        Lz = np.einsum("...ij,...ijmk->...imk", lt, dr_dz)
        w = lt[..., :, None, :] * self.S[n][:, None] - np.einsum("...imk,ms->...isk", Lz, self.S[:n])
        gP = np.zeros(P_.shape)
        for s in range(n + 1):
            gP[..., s:s + K, :] += w[..., :, s, :]
        gq = np.swapaxes(gP[..., n:, :], -1, -2)
        e = self.nominal[n:].T - q
        c = self.costs
        gq[..., :-1] -= cost_derivative(c.C, e[..., :-1])
        gq[..., -1] -= cost_derivative(c.T, e[..., -1])
        gF = cost_derivative(c.P, F) - np.swapaxes(np.einsum("...ij,...ijk->...ik", lt, dr_dF), -1, -2)
        return self.join(gq, gF, np.swapaxes(dn - r, -1, -2))

    def points_from_forces(self, F):
        """The N points of the model's Euler recursion under forces F (..., K, D)."""
        n, S = self.n, self.S
        P_ = np.empty(F.shape[:-2] + (self.N, self.D))
        P_[..., :n, :] = self.fixed
        for i in range(self.K):
            W = P_[..., i:i + n, :]
            r = P.response(self.plant, S[:n, :n] @ W, F[..., i, :])
            P_[..., i + n, :] = (r - S[n, :n] @ W) / S[n, n]
        return P_

    def estimate(self, F):
        return self.points_from_forces(np.asarray(F, float).reshape(self.D, self.K).T)

    def rollout(self, F):
        P_ = self.points_from_forces(np.swapaxes(np.asarray(F, float), -1, -2))
        return np.swapaxes(P_[..., self.n:, :], -1, -2)

    def multipliers(self, q, F):
        q, F = np.asarray(q, float), np.asarray(F, float)
        n, K, S = self.n, self.K, self.S
        z, _ = self._stencil_state(self.points(self.join(q, F, np.zeros_like(q))))
        dr_dz, _ = P.partials(self.plant, z, np.swapaxes(F, -1, -2))
        e = self.nominal[n:].T - q
        dC = np.empty(e.shape)
        dC[..., :-1] = cost_derivative(self.costs.C, e[..., :-1])
        dC[..., -1] = cost_derivative(self.costs.T, e[..., -1])
        dC = np.swapaxes(dC, -1, -2)
        lam = np.zeros(dC.shape)
        Lz = np.zeros(dC.shape[:-1] + (n, self.D))
        for i in range(K - 1, -1, -1):
            p = i + n
            acc = dC[..., i, :].copy()
            for s in range(n):
                ii = p - s
                if ii < K:
                    acc -= lam[..., ii, :] * S[n, s] - np.einsum("...mk,m->...k", Lz[..., ii, :, :], S[:n, s])
            lam[..., i, :] = acc / S[n, n]
            Lz[..., i, :, :] = np.einsum("...j,...jmk->...mk", lam[..., i, :], dr_dz[..., i, :, :, :])
        return np.swapaxes(lam, -1, -2)

    def feasible_point(self, F, polish=True):
        F = np.asarray(F, float)
        q = self.rollout(F)
        x = self.join(q, F, self.multipliers(q, F))
        if polish:
            c = np.swapaxes(self.split(self.grad(x))[2], -1, -2)
            z, _ = self._stencil_state(self.points(x))
            _, B = P.partials(self.plant, z, np.swapaxes(F, -1, -2))
            F = F + np.swapaxes(np.linalg.solve(B, c[..., None])[..., 0], -1, -2)
            x = self.join(q, F, self.multipliers(q, F))
        return x

    def reduced_cost(self, F):
        F = np.asarray(F, float)
        q = self.rollout(F)
        return self.cost(self.join(q, F, np.zeros_like(q)))


def forward_difference(grad, x, dx=1e-10, colouring=None):
    """Forward-difference Jacobian of a batched ``grad`` at x: (J, evaluations).

    ``colouring`` = (colour, pattern) perturbs the variables of one colour together (fpirhc.method.jacobian).
    """
    x = np.asarray(x, float)
    nx = x.size
    h = (x + dx) - x
    if colouring is None:
        G = grad(np.concatenate([x[None], x + np.diag(h)]))
        return ((G[1:] - G[0]) / h[:, None]).T, nx
    colour, pattern = colouring
    ncol = int(colour.max()) + 1
    X = np.broadcast_to(x, (ncol + 1, nx)).copy()
    X[1 + colour, np.arange(nx)] = x + h
    G = grad(X)
    return np.where(pattern, ((G[1 + colour] - G[0]) / h[:, None]).T, 0.0), ncol
