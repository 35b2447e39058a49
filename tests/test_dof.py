"""Chains of D oscillators and the third-order chain (issue 25), against independent references.

- the chain of 2 is the paper's plant (parameters, and scenario=chain plant.dof=2 runs fig9 bit for bit);
- the chain rule: relaxed coupling springs at the uncoupled rest, every block's model error the paper's;
- the third-order chain's plant function against its definition ``(a - q'') / tau`` and central differences;
- grad Psi, the exact J and the exact reduced Hessian against central differences for D = 5, order 3;
- the Riccati Newton step of D > 2 (the banded products over a_i's and b_i's nonzeros, P's lower half) against a dense
  solve with the exact reduced Hessian, for a chain of 8 (order 2) and of 5 (order 3), and its convex model a bounded
  descent direction;
- the order-3 kinematic block (PD and PID type) driving a known linear third-order system to its reference, against
  the error's analytic solution (a matrix exponential);
- bad ``plant.dof`` (0, 33, 2.5) rejected in one line before anything runs (ConfigError; the sweep exits 2).
"""
from __future__ import annotations

from math import comb

import numpy as np
import pytest
from scipy.linalg import expm

import fpirhc
from fpirhc.method import _ipopt
from fpirhc.method.chains import (MAX_DOF, LaggedChainParams, ThirdOrderChain, block_shift, chain_params, chain_plants,
                                  chain_start)
from fpirhc.method.costs import HorizonCosts
from fpirhc.method.horizon import HorizonProblem
from fpirhc.method.optimizer import OptimizerSettings, solve_horizon
from fpirhc.method.plant import TABLE1_EXACT, TABLE1_FACTORS, VanDerPolChain, VanDerPolParams, approximate_params
from fpirhc.method.tracking import AdaptiveTracker, TrackingSettings
from fpirhc.runs import config as C
from fpirhc.runs.config import ConfigError
from fpirhc.runs.scenarios import scenario_config
from fpirhc.runs.simulate import build

from riccati_checks import check_convex_step, check_newton_system, exact_hessian as _exact_hessian  # noqa: E402
from riccati_checks import reduced_grad as _reduced_grad  # noqa: E402 - tests/ helpers, the same checks as test_hessian's
from test_hessian import MILD  # noqa: E402


def _numeric_columns(df):
    return [c for c in df.columns if df[c].dtype != object]


# ---------------------------------------------------------------------------------------------- the chain rule
def test_chain_of_two_is_the_paper_plant():
    assert chain_params(2) == TABLE1_EXACT
    assert chain_params(2, factors=TABLE1_FACTORS) == approximate_params(TABLE1_EXACT)
    assert np.array_equal(chain_start(2), np.zeros(2))
    fig9, chain = build(scenario_config("fig9")), build(scenario_config("chain", **{"plant.dof": 2}))
    assert np.array_equal(fig9.exact.p, chain.exact.p) and np.array_equal(fig9.model.p, chain.model.p)
    assert np.array_equal(chain.start, np.zeros((2, 2)))
    assert C.MAX_DOF == MAX_DOF


@pytest.mark.parametrize("rule", ["transpose", "shooting"])
def test_scenario_chain_of_two_runs_fig9_bit_for_bit(rule):
    a = fpirhc.simulate("fig9", T=0.3, **{"optimizer.rule": rule})
    b = fpirhc.simulate("chain", T=0.3, **{"plant.dof": 2, "optimizer.rule": rule})
    for ta, tb in ((a.steps, b.steps), (a.horizons, b.horizons)):
        assert list(ta.columns) == list(tb.columns)
        for c in _numeric_columns(ta):
            np.testing.assert_array_equal(ta[c].to_numpy(), tb[c].to_numpy(), err_msg=c)
    for c in ("F_opt", "lambda_opt", "eigenvalues"):
        for x, y in zip(a.horizons[c], b.horizons[c]):
            np.testing.assert_array_equal(x, y, err_msg=c)


def test_chain_rule_relaxes_every_spring_and_repeats_the_model_error():
    D = 5
    ex, mo = chain_params(D), chain_params(D, factors=TABLE1_FACTORS)
    s = block_shift(TABLE1_EXACT)
    assert s == 16.0
    L0 = np.array(ex.L0)
    np.testing.assert_array_equal(np.diff(L0) - ex.L12, np.zeros(D - 1))  # each coupling relaxed at the rest
    assert ex.m == (1.0, 2.0, 1.0, 2.0, 1.0) and ex.k == (10.0, 15.0, 10.0, 15.0, 10.0)
    err = np.array(mo.L0) - L0  # the model error of each oscillator is its counterpart's in the paper's pair
    np.testing.assert_allclose(err[2:], err[:-2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(err[:2], np.array(approximate_params(TABLE1_EXACT).L0) - TABLE1_EXACT.L0, atol=1e-15)
    np.testing.assert_array_equal(chain_start(D), [0.0, 0.0, 16.0, 16.0, 32.0])
    assert chain_params(1).k12 == 0.0 and chain_params(1).dof == 1


# ---------------------------------------------------------------------------------------------- the third order
def _lagged(D=5, tau=0.05, factors=None):
    return ThirdOrderChain(LaggedChainParams(chain_params(D, factors=factors), tau))


def _state(D, rng):
    z = rng.normal(size=(3, D))
    z[0] += chain_params(D).L0  # near the rest positions: every coupling's d away from 0
    return z


def test_third_order_chain_is_the_lagged_chain():
    D, tau = 5, 0.05
    plant, chain = _lagged(D, tau), VanDerPolChain(chain_params(D))
    rng = np.random.default_rng(11)
    z, F = _state(D, rng), rng.normal(size=D)
    a = chain.response(z[:2], F)
    np.testing.assert_allclose(plant.response(z, F), (a - z[2]) / tau, rtol=1e-14, atol=1e-12)
    DZ, DF = plant.partials(z, F)
    h = 1e-6
    for m in range(3):
        for k in range(D):
            e = np.zeros((3, D))
            e[m, k] = h
            fd = (plant.response(z + e, F) - plant.response(z - e, F)) / (2 * h)
            np.testing.assert_allclose(DZ[:, m, k], fd, rtol=1e-6, atol=1e-5)
    for k in range(D):
        e = np.zeros(D)
        e[k] = h
        np.testing.assert_allclose(DF[:, k], (plant.response(z, F + e) - plant.response(z, F - e)) / (2 * h),
                                   rtol=1e-7, atol=1e-6)
    # the second plant function: central differences of the contracted partials
    w = rng.normal(size=D)
    hzz, hzF = plant.second_derivatives(z, F, w)
    for m in range(3):
        for k in range(D):
            e = np.zeros((3, D))
            e[m, k] = h
            fd = np.einsum("j,jol->ol", w, plant.partials(z + e, F)[0] - plant.partials(z - e, F)[0]) / (2 * h)
            np.testing.assert_allclose(hzz[m, k], fd, rtol=1e-6, atol=1e-5)
    assert not hzF.any()


def _problem_d5(N=8):
    """A D = 5 third-order horizon off its nominal, with Table 1's model error and smooth costs."""
    model = _lagged(5, factors=TABLE1_FACTORS)
    rng = np.random.default_rng(7)
    z0 = _state(5, rng) * np.array([[1.0], [0.3], [0.3]])
    nominal = z0[0] + 0.05 * rng.normal(size=(N, 5))
    return HorizonProblem(model, z0, nominal, 1e-2, MILD)


def _richardson(f, x, c, h):
    def central(hh):
        e = np.zeros_like(x)
        e[c] = hh
        return (f(x + e) - f(x - e)) / (2 * hh)
    return (4.0 * central(h / 2) - central(h)) / 3.0  # truncation O(h^4)


def test_grad_psi_and_exact_jacobian_d5_order3_equal_central_differences():
    hp = _problem_d5()
    assert (hp.n, hp.D, hp.nx) == (3, 5, 3 * 5 * 5)
    rng = np.random.default_rng(1)
    x = hp.initial_guess() + 0.05 * rng.normal(size=hp.nx)
    g = hp.grad(x)
    gc = np.array([_richardson(lambda v: np.atleast_1d(hp.psi(v)), x, c, 1e-4)[0] for c in range(hp.nx)])
    # Psi is a sum of O(1) terms whose constraints divide by dt^3 = 1e-6: round-off O(eps |Psi| / h) ~ 1e-8
    np.testing.assert_allclose(g, gc, rtol=0, atol=1e-7 * np.abs(g).max())
    J, _ = hp.jacobian(x, mode="exact")
    Jc = np.column_stack([_richardson(hp.grad, x, c, 1e-4) for c in range(hp.nx)])
    np.testing.assert_allclose(J, Jc, rtol=0, atol=1e-7 * np.abs(J).max())
    # the paper's forward differences estimate the same matrix (to their own O(dx) + round-off error)
    Jf, _ = hp.jacobian(x, mode="auto", g=g)
    assert np.abs(Jf - J).max() < 1e-3 * np.abs(J).max()


@pytest.mark.parametrize("kind", ["zero", "random"])
def test_exact_reduced_hessian_d5_order3_equals_central_differences(kind):
    hp = _problem_d5()
    F = np.zeros(hp.D * hp.K) if kind == "zero" else np.random.default_rng(3).normal(scale=0.5, size=hp.D * hp.K)
    Hm = _exact_hessian(hp, F)
    np.testing.assert_allclose(Hm, Hm.T, rtol=0, atol=1e-12 * np.abs(Hm).max())
    Hc = np.column_stack([_richardson(lambda v: _reduced_grad(hp, v), F, c, 1e-3 * max(1.0, abs(F[c])))
                          for c in range(F.size)])
    np.testing.assert_allclose(Hm, Hc, rtol=0, atol=1e-6 * np.abs(Hm).max())


def _chain8(N=12):
    """A D = 8 order-2 chain horizon off its nominal (the model with Table 1's errors), smooth costs."""
    _, model, z0 = chain_plants(8)
    rng = np.random.default_rng(8)
    z = z0 + np.vstack([0.2 * rng.normal(size=8), 0.5 * rng.normal(size=8)])
    return HorizonProblem(model, z, z0[0] + 0.05 * rng.normal(size=(N, 8)), 1e-2, MILD)


@pytest.mark.parametrize("kind", ["zero", "random", "near"])
@pytest.mark.parametrize("make", [_chain8, _problem_d5], ids=["chain8", "d5_order3"])
def test_riccati_step_for_d_above_2_solves_the_newton_system(make, kind):
    hp = make()
    assert hp.D > 2  # the banded stage (method/_riccati_kernels.py, _stage_sparse)
    DK = hp.D * hp.K
    if kind == "zero":
        F = np.zeros(DK)
    elif kind == "random":
        F = np.random.default_rng(5).normal(scale=0.5, size=DK)
    else:  # near the minimum, where H is positive definite: the Cholesky path of the gains
        sol = solve_horizon(hp, OptimizerSettings(rule="shooting", iterations=60, record_eigenvalues=False))
        F = hp.split(sol.x)[1].ravel() * (1.0 + 0.05 * np.random.default_rng(6).normal(size=DK))
    F = np.ascontiguousarray(F)
    # uncorrected (tau < 0: the inverse's path) and the Cholesky path against a dense solve; the dense solve's and
    # the recursion's round-off: O(eps cond(H)) relative; cond(H) is 2e1..2e4 for the chain of 8 and up to 1.5e8
    # (d5 at F = 0): eps cond <= 3.4e-8, below the tolerance
    code = check_newton_system(hp, F, max_cond=3e8)
    if kind == "near":
        assert code == 0  # the point must exercise the Cholesky path
    check_convex_step(hp, F, (1e-3, 1.0))  # the convex damped model: a descent direction of length <= |g| / mu


@pytest.mark.parametrize("pid", [False, True], ids=["PD", "PID"])
def test_order3_kinematic_block_drives_a_linear_third_order_system_to_its_reference(pid):
    """Linear plant ``tau q''' + q'' = (-k (q - L0) + F) / m`` with its exact model, non-adaptive: the force makes
    q''' = q'''_des, so the error obeys the kinematic block's law, (d/dt + Lambda)^3 e = 0 (PD) or
    (d/dt + Lambda)^4 e_int = 0 (PID, from t = 0). Compared with that linear ODE's solution, exp(A t) e(0)."""
    lin = VanDerPolParams(m=(2.0,), k=(3.0,), L0=(0.5,), b=(0.0,), a=(0.0,), k12=0.0)
    plant = ThirdOrderChain(LaggedChainParams(lin, 0.1))
    dt, T, Lam, w = 1e-4, 2.0, 6.0, 1.3
    tracker = AdaptiveTracker(plant, dt, TrackingSettings(adaptive=False, Lambda=Lam, t_switch=0.0 if pid else 1e9))
    e0 = np.array([0.1, -0.2, 0.3])  # e, e', e'' at t = 0 (e = q_ref - q)
    ref = lambda t: np.array([np.sin(w * t), w * np.cos(w * t), -w ** 2 * np.sin(w * t), -w ** 3 * np.cos(w * t)])
    z = (ref(0.0)[:3] - e0).reshape(3, 1)
    S = int(round(T / dt))
    errs = np.empty((S + 1, 3))
    for s in range(S + 1):
        t = s * dt
        tr = ref(t)
        errs[s] = tr[:3] - z[:, 0]
        F, _, _ = tracker.control(t, tr.reshape(4, 1), z)
        r = plant.response(z, F)
        z[:2] += dt * z[1:]
        z[2] += dt * r
    # the error's law as a linear ODE: (d/dt + Lambda)^k y = 0 in companion form
    k = 4 if pid else 3
    A = np.zeros((k, k))
    A[:-1, 1:] = np.eye(k - 1)
    A[-1] = [-comb(k, m) * Lam ** (k - m) for m in range(k)]
    y0 = np.concatenate([[0.0], e0]) if pid else e0  # PID: y = e_int (0 at the start), y' = e, ...
    t = np.arange(S + 1) * dt
    want = np.array([(expm(A * ti) @ y0)[1 if pid else 0] for ti in t[::100]])
    got = errs[::100, 0]
    # explicit Euler of the loop and of the reference: O(dt) deviations, ~1e-4 of the initial error here
    np.testing.assert_allclose(got, want, rtol=0, atol=2e-3 * np.abs(e0).max())
    # and the law does drive it to the reference: (d/dt + 6)^3 or ^4 leaves a few 1e-4 of it after 2 s
    assert abs(errs[-1, 0]) < 5e-3 * np.abs(e0).max() and abs(errs[0, 0]) == pytest.approx(0.1)
    assert np.abs(errs[-2000:, 0]).max() < 0.02 * np.abs(errs[:2000, 0]).max()


# ---------------------------------------------------------------------------------------------- every step rule
@pytest.mark.parametrize("scenario", ["chain", "third_order"])
def test_every_step_rule_runs_on_chains_and_records_keep_their_meaning(scenario):
    D, N = 3, 6
    n = 3 if scenario == "third_order" else 2
    rules = ["transpose", "newton_bounded", "shooting"] + (["ipopt"] if _ipopt.available() else [])
    for rule in rules:
        r = fpirhc.simulate(scenario, T=0.1, **{"plant.dof": D, "optimizer.rule": rule})
        assert r.status.value == "ok", (rule, r.message)
        assert r.horizons.eigenvalues.iloc[0].shape == ((N - n) * 3 * D,)
        assert len(r.horizons) == -(-100 // (N - n)) and {f"q{j}" for j in range(1, D + 1)} <= set(r.steps.columns)
        if rule in ("shooting", "ipopt"):
            # converged to the round-off floor of the residuals, ~ eps |q| / dt^n (4e-9 for n = 2, 4e-6 for n = 3:
            # the constraints are in units of q^(n)); shooting polishes its residuals, IPOPT stops at its tol
            floor = 10.0 * np.finfo(float).eps * 50.0 / 1e-3 ** n  # |q| < 50 m here
            assert np.median(r.horizons.grad_after) < floor, (rule, floor)


# ---------------------------------------------------------------------------------------------- bad plant.dof
@pytest.mark.parametrize("value, text", [(0, "plant.dof=0 outside 1..32"), (33, "plant.dof=33 outside 1..32"),
                                         (2.5, "plant.dof must be an integer")])
def test_bad_dof_is_rejected_in_one_line(value, text):
    for scenario in ("chain", "third_order"):
        with pytest.raises(ConfigError, match=text) as e:
            scenario_config(scenario, **{"plant.dof": value})
        assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="plant.dof=3 applies to plant.name=chain or third_order"):
        scenario_config("fig9", **{"plant.dof": 3})


@pytest.mark.parametrize("value", ["0", "33", "2.5"])
def test_sweep_rejects_bad_dof_before_anything_runs(tmp_path, capsys, value):
    from fpirhc.runs import sweep

    store = tmp_path / "store"
    code = sweep.main(["scenario=chain", f"plant.dof={value}", f"store={store}"])
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "plant.dof" in lines[0], err
    assert "job(s)" not in out and not store.exists()


@pytest.mark.parametrize("overrides, text", [
    ({"constraint.velocity": "central"}, "third_order takes 'forward' only"),
    ({"plant.tau": 1e-4}, "plant.tau=0.0001 must be >= dt"), ({"plant.factor_tau": 0.01}, "approximate tau 0.0005"),
    ({"horizon": 4}, r"horizon=4 too short; allowed: an integer >= 5 \(order 3 \+ 2\)")])
def test_third_order_rejects_what_it_cannot_run(overrides, text):
    with pytest.raises(ConfigError, match=text):
        scenario_config("third_order", **overrides)
    assert scenario_config("chain", horizon=4).horizon == 4  # order 2: N >= 4
