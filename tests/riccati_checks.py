"""Checks of the shooting rule's Riccati Newton step (method/_riccati_kernels.py), shared by tests/test_hessian.py
(the paper's plant, a chain of 3, a third-order oscillator) and tests/test_dof.py (chains with D > 2): the step
against a dense solve with the exact reduced Hessian, its inertia verdict, and the convex damped model."""
from __future__ import annotations

import numpy as np

from fpirhc.method import _hessian_kernels as hx
from fpirhc.method import _riccati_kernels as rx
from fpirhc.method._compile import Kernel, as_c

__all__ = ["direction", "reduced_grad", "exact_hessian", "check_newton_system", "check_convex_step"]

_hessian = Kernel(hx.reduced_hessian_into)
direction = Kernel(rx.newton_direction_into)
"""(H, f2, F, tau, mu, convex, d, g, sized) -> code: the Newton step d and the reduced gradient g at F."""


def reduced_grad(hp, F):
    """The F block of grad Psi at F's unpolished feasible point (rollout, adjoint)."""
    return hp.split(hp.grad(hp.feasible_point(F.reshape(hp.D, hp.K), polish=False)))[1].ravel()


def exact_hessian(hp, F):
    """The dense exact reduced Hessian at F (H v column by column)."""
    Hm = np.empty((F.size, F.size))
    _hessian(hp.H, hp.plant.second, as_c(F), Hm)
    return Hm


def check_newton_system(hp, F, max_cond=None) -> int:
    """The Riccati step at F against ``np.linalg.solve(H, -g)`` with the dense exact Hessian H: uncorrected (tau < 0,
    whatever H's inertia) and, where H is positive definite beyond round-off, the exact model's Cholesky path
    (tau = 0); the exact model reports -1 where H has an eigenvalue below -1e-9 max |H| (eigenvalues within
    round-off of 0 are not judged). ``max_cond``: cond(H) asserted below it (the tolerance's justification).
    Returns the exact model's code.

    Tolerances: g against the rollout's reduced gradient to 1e-12 (the same sums, another path); the step to
    1e-7 of its largest entry (the dense solve's and the recursion's round-off, O(eps cond(H)))."""
    Hm = exact_hessian(hp, F)
    d, g = np.empty(F.size), np.empty(F.size)
    assert direction(hp.H, hp.plant.second, F, -1.0, 0.0, False, d, g, True) == 0  # uncorrected
    np.testing.assert_allclose(g, reduced_grad(hp, F), rtol=1e-12, atol=1e-12 * np.abs(g).max())
    ref = np.linalg.solve(Hm, -g)
    if max_cond is not None:
        assert np.linalg.cond(Hm) < max_cond
    np.testing.assert_allclose(d, ref, rtol=0, atol=1e-7 * np.abs(ref).max())
    code = direction(hp.H, hp.plant.second, F, 0.0, 0.0, False, d, g, True)  # the Cholesky path
    ev, big = np.linalg.eigvalsh(Hm), np.abs(Hm).max()
    if ev.min() > 1e-9 * big:
        assert code == 0
        np.testing.assert_allclose(d, ref, rtol=0, atol=1e-7 * np.abs(ref).max())
    elif ev.min() < -1e-9 * big:
        assert code == -1
    return code


def check_convex_step(hp, F, mus):
    """The convex damped model at F for each mu: a descent direction (g . d < 0) of length at most |g| / mu."""
    d, g = np.empty(F.size), np.empty(F.size)
    for mu in mus:
        assert direction(hp.H, hp.plant.second, F, 1e-8, mu, True, d, g, True) == 0
        assert g @ d < 0
        assert np.linalg.norm(d) <= np.linalg.norm(g) / mu * (1 + 1e-9)
