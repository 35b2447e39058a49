"""Jacobian: forward differences against central differences of the analytic gradient; coloured = full."""
import numpy as np
import pytest

from fpirhc.method import _horizon_kernels as hk
from fpirhc.method import _jacobian_kernels as jk
from fpirhc.method.horizon import HorizonProblem
from fpirhc.method.jacobian import coloring, coloured_columns, jtj_eigenvalues
from fpirhc.method.plant import ThirdOrderOscillator

from fig9_horizon import COSTS9
from fig9_horizon import fig9_problem as _fig9_problem


def fig9_problem(N, offset=0.01, k=700):
    return _fig9_problem(N, offset, k)


@pytest.mark.parametrize("N", [6, 10, 20])
def test_forward_difference_matches_central_difference(N):
    hp = fig9_problem(N)
    rng = np.random.default_rng(N)
    x = hp.initial_guess() + rng.normal(scale=[1e-3] * (2 * hp.D * hp.K) + [1e-2] * (hp.D * hp.K), size=hp.nx)
    J, evals = hp.jacobian(x, dx=1e-10, mode="full")
    assert evals == hp.nx
    h = 1e-6
    E = np.eye(hp.nx) * h
    Jc = ((hp.grad(x + E) - hp.grad(x - E)) / (2 * h)).T
    # DESIGN.md 2: forward differences at dx = 1e-10 agree with central ones to about 1e-6 relative
    assert np.abs(J - Jc).max() / np.abs(Jc).max() < 1e-5


@pytest.mark.parametrize("N", [6, 12, 40])
@pytest.mark.parametrize("third_order", [False, True])
def test_coloured_equals_full(N, third_order):
    if third_order:
        hp = HorizonProblem(ThirdOrderOscillator(), np.array([[0.1], [0.2], [0.3]]), np.zeros((N, 1)), 1e-3, COSTS9)
    else:
        hp = fig9_problem(N)
    x = hp.initial_guess() + 1e-3
    Jf, nf = hp.jacobian(x, mode="full")
    Jc, nc = hp.jacobian(x, mode="coloured")
    assert nc == 3 * hp.D * min(hp.K, 2 * hp.n + 1)
    assert np.abs(Jc - Jf).max() <= 1e-9 * np.abs(Jf).max()
    _, pattern = coloring(hp.D, hp.K, hp.n)
    assert not np.any(Jf[~pattern]), "entries outside the band must be exactly zero"


def test_auto_picks_fewer_evaluations():
    hp6, hp40 = fig9_problem(6), fig9_problem(40)
    for hp in (hp6, hp40):
        _, n = hp.jacobian(hp.initial_guess(), mode="auto")
        assert n == min(hp.nx, 3 * hp.D * min(hp.K, 5))


def test_jacobian_is_nearly_symmetric_and_jtj_spans_decades():
    hp = fig9_problem(6)
    J, _ = hp.jacobian(hp.initial_guess() + 1e-4, mode="full")
    assert np.abs(J - J.T).max() < 1e-5 * np.abs(J).max()  # a Hessian, up to FD error
    ev = jtj_eigenvalues(J)
    assert ev.shape == (24,) and np.all(np.diff(ev) >= 0)
    assert ev.min() > -1e-9 * ev.max()
    assert ev.max() > 1e12  # DESIGN.md 2: up to about 1e13, dominated by 1/dt^2


def test_unknown_mode():
    hp = fig9_problem(6)
    with pytest.raises(ValueError, match="allowed: full, coloured, auto"):
        hp.jacobian(hp.initial_guess(), mode="sparse")


def test_step_below_the_resolution_of_x_is_the_smallest_representable_one():
    # |lambda| = 1e8: lambda + 1e-10 == lambda, the paper's step does not exist there. The Jacobian is then
    # taken with the smallest step that changes x: finite (no division by a zero step), its spectrum recordable
    hp = fig9_problem(6)
    x = hp.initial_guess()
    x[2 * hp.D * hp.K:] = 1e8
    assert np.all(x[2 * hp.D * hp.K:] + 1e-10 == x[2 * hp.D * hp.K:])
    J, _ = hp.jacobian(x, 1e-10, mode="full")
    assert np.all(np.isfinite(J)) and np.abs(J).max() > 0
    assert np.all(np.isfinite(jtj_eigenvalues(J)))


def test_eigenvalues_of_a_non_finite_jacobian_are_nan():
    J = np.eye(3)
    J[0, 1] = np.inf
    assert np.isnan(jtj_eigenvalues(J)).all()


def _jacobian_by_full_gradients(hp, x, mode, dx=1e-10):
    """J as the paper defines it, one full grad Psi per perturbation group: every row of grad Psi(x + h) is
    computed again (the kernel computes only the rows a perturbation reaches)."""
    from fpirhc.method.jacobian import coloured_columns

    colour, pattern, ncol = coloured_columns(hp.D, hp.K, hp.band, mode)
    g0 = hp.grad(x)
    h = (x + dx) - x
    small = h == 0.0
    h[small] = np.nextafter(x[small], np.inf) - x[small]
    J = np.zeros((hp.nx, hp.nx))
    for c in range(ncol):
        members = colour == c
        xp = x.copy()
        xp[members] = x[members] + h[members]
        gp = hp.grad(xp)
        for m in np.flatnonzero(members):
            rows = pattern[:, m]
            J[rows, m] = (gp[rows] - g0[rows]) / (xp[m] - x[m])
    return J


def _chain3(N):
    from fpirhc.method.plant import VanDerPolChain, VanDerPolParams

    p = VanDerPolParams(m=(1.0, 2.0, 1.5), k=(10.0, 15.0, 12.0), L0=(-5.0, 3.0, 11.0), b=(1.2, 1.3, 1.1),
                        a=(0.4, 0.5, 0.45), sigma=1.2, k12=16.0, L12=8.0)
    z0 = np.array([[-5.1, 3.2, 10.8], [0.3, -0.2, 0.1]])
    return HorizonProblem(VanDerPolChain(p), z0, z0[0] + 0.05 * np.ones((N, 3)), 1e-2, COSTS9)


@pytest.mark.parametrize("plant", ["coupled", "chain3", "third_order"])
@pytest.mark.parametrize("N", [6, 9, 30])
@pytest.mark.parametrize("velocity", ["forward", "backward", "central"])
def test_jacobian_is_the_full_gradients_number_for_number(plant, N, velocity):
    """The kernel re-evaluates only the constraints and rows a perturbation reaches; the other rows are
    grad Psi(x)'s. So J equals the paper's definition, one full gradient per group, bit for bit: for every
    plant, both modes, every constraint reading, and at a point far from the constraints (lambda large)."""
    from fpirhc.method.horizon import ConstraintSettings

    if plant == "third_order" and velocity != "forward":
        pytest.skip("backward and central velocities are for second-order models")
    base = {"coupled": lambda: fig9_problem(N), "chain3": lambda: _chain3(N),
            "third_order": lambda: HorizonProblem(ThirdOrderOscillator(), np.array([[0.1], [0.2], [0.3]]),
                                                  np.linspace(0.0, 1.0, N)[:, None], 1e-3, COSTS9)}[plant]()
    hp = HorizonProblem(base.plant, base.z0, base.nominal, base.dt, base.costs,
                        ConstraintSettings(velocity=velocity, scale="force" if N == 9 else "acceleration"))
    rng = np.random.default_rng(N)
    nq = hp.D * hp.K
    for x in (hp.initial_guess(), hp.initial_guess() + rng.normal(size=hp.nx) * np.repeat([1e-2, 5.0, 1e3], nq)):
        for mode in ("full", "coloured"):
            J, _ = hp.jacobian(x, 1e-10, mode=mode)
            want = _jacobian_by_full_gradients(hp, x, mode)
            np.testing.assert_array_equal(J, want)
            # fresh: the solvers' call straight after grad Psi at x, reusing its rows and the plant's partials
            colour, pattern, ncol = coloured_columns(hp.D, hp.K, hp.band, mode)
            g = np.empty(hp.nx)
            hk.grad_into(hp.H, hp.ws, x, g)
            jk.jacobian_into(hp.H, hp.ws, x, g, 1e-10, colour, pattern, ncol, J, True)
            np.testing.assert_array_equal(J, want)


def _richardson_jacobian(hp, x):
    """Central differences of the analytic gradient, Richardson-extrapolated (h, h/2); the q steps absolute
    (1e-6: the paper's costs have their scale at A = 1e-3), the F and lambda steps relative."""
    nq = hp.nx // 3
    h = np.r_[np.full(nq, 1e-6), 1e-5 * np.maximum(1e-2, np.abs(x[nq:]))]

    def central(step):
        E = np.diag(step)
        return ((hp.grad(x + E) - hp.grad(x - E)) / (2 * step)[:, None]).T  # row m: the step of variable m

    return (4 * central(h / 2) - central(h)) / 3


@pytest.mark.parametrize("plant", ["coupled", "chain3", "third_order"])
@pytest.mark.parametrize("velocity", ["forward", "backward", "central"])
def test_exact_jacobian_matches_extrapolated_central_differences(plant, velocity):
    """``optimizer.jacobian=exact``: the analytic J (the KKT matrix) against Richardson-extrapolated central
    differences of grad Psi, to 1e-7 of its largest entry (measured: 1e-9 .. 9e-9); symmetric exactly; and
    the paper's forward differences at dx = 1e-10 within 1e-3 of it (measured: 3e-6 .. 3e-4)."""
    from fpirhc.method.horizon import ConstraintSettings

    if plant == "third_order" and velocity != "forward":
        pytest.skip("backward and central velocities are for second-order models")
    base = {"coupled": lambda: fig9_problem(8), "chain3": lambda: _chain3(9),
            "third_order": lambda: HorizonProblem(ThirdOrderOscillator(), np.array([[0.1], [0.2], [0.3]]),
                                                  np.linspace(0.0, 1.0, 9)[:, None], 1e-3, COSTS9)}[plant]()
    hp = HorizonProblem(base.plant, base.z0, base.nominal, base.dt, base.costs,
                        ConstraintSettings(velocity=velocity, scale="force" if velocity == "central" else "acceleration"))
    rng = np.random.default_rng(7)
    x = hp.initial_guess() + rng.normal(size=hp.nx) * np.repeat([1e-2, 5.0, 50.0], hp.nx // 3)
    J, evals = hp.jacobian(x, mode="exact")
    assert evals == 1
    scale = np.abs(J).max()
    assert np.abs(J - _richardson_jacobian(hp, x)).max() <= 1e-7 * scale
    np.testing.assert_array_equal(J, J.T)
    assert np.abs(J - hp.jacobian(x, 1e-10, mode="full")[0]).max() <= 1e-3 * scale


@pytest.mark.parametrize("rule", ["transpose", "newton_bounded", "shooting"])
def test_exact_jacobian_is_the_one_the_solvers_use_and_record(rule):
    """The step rules take the exact J when asked, and its J^T J spectrum is what they record: one step of the
    paper's rule from x0 records the spectrum of J(x0); shooting that of J at its solution."""
    from fpirhc.method.optimizer import OptimizerSettings, solve_horizon

    hp = fig9_problem(6, offset=0.5)
    settings = OptimizerSettings(rule=rule, jacobian="exact", iterations=1 if rule != "shooting" else 30)
    sol = solve_horizon(hp, settings)
    at = hp.initial_guess() if rule != "shooting" else sol.x
    J, _ = hp.jacobian(at, mode="exact")
    expected = np.linalg.eigvalsh(J.T @ J)
    assert np.abs(sol.eigenvalues - expected).max() <= 1e-9 * expected.max()
    if rule != "shooting":
        assert sol.grad_evals == 1 + 1 + 1  # g(x0), the exact J, g(x1)
        fd = solve_horizon(hp, OptimizerSettings(rule=rule, iterations=1))
        assert fd.grad_evals == 1 + hp.nx + 1
        assert not np.array_equal(fd.x, sol.x)  # the J differs, so the step does


@pytest.mark.parametrize("rule", ["transpose", "lm", "shooting"])
def test_recorded_forward_difference_jacobian_is_the_one_at_its_point(rule):
    """The solvers estimate the paper's J straight after grad Psi at the same point, reusing its rows and the
    plant's partials (``fresh``), except after a rejected lm step (whose trial point the workspace then holds):
    what they return is J at that point, number for number. The step rules re-estimate it every step here, so
    the J of an n-step solve is J(x_{n-1}), x_{n-1} the same rule's (n-1)-step iterate; shooting's is J at its
    solution."""
    from fpirhc.method.optimizer import OptimizerSettings, solve_horizon

    hp = fig9_problem(6, offset=0.5)
    if rule == "shooting":
        sol = solve_horizon(hp, OptimizerSettings(rule=rule, iterations=30, jacobian="full"))
        np.testing.assert_array_equal(sol.jacobian, hp.jacobian(sol.x, mode="full")[0])
        return
    settings = dict(rule=rule, jacobian="full", jacobian_every=1, lm_mu=1e-9)
    xs = [hp.initial_guess()] + [solve_horizon(hp, OptimizerSettings(iterations=n, **settings)).x for n in range(1, 9)]
    if rule == "lm":  # the case the test is for: rejected steps (x unchanged) followed by a Jacobian
        assert any(np.array_equal(a, b) for a, b in zip(xs, xs[1:]))
    for n in range(1, 9):
        sol = solve_horizon(hp, OptimizerSettings(iterations=n, **settings))
        np.testing.assert_array_equal(sol.jacobian, hp.jacobian(xs[n - 1], mode="full")[0], err_msg=f"step {n}")
