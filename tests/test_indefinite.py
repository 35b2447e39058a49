"""The shooting rule's step where the exact step is refused (for inertia or the trust radius),
``optimizer.indefinite`` (issue 25d): 'convex' (the default: the convex model damped by mu I) and 'shift' (first the
exact Hessian plus delta I, IPOPT's inertia correction, delta grown until positive definite and within the radius).

- the key: bad values refused in one line before anything runs (ConfigError; the sweep exits 2, the store untouched);
  the default keeps every earlier run id (a LATER_KEYS entry);
- the shifted Riccati step (``newton_step(..., mu, False, d)``) is the solve of (H + mu I) d = -g with the dense
  exact Hessian H, refused exactly where H + mu I is indefinite, and a descent direction where taken;
- on horizons whose exact Hessian is indefinite along the path, 'shift' reaches tol at the optimum 'convex' and
  IPOPT reach (within the bound the gradients give);
- the key reaches the compiled closed loop through a run's configuration.
"""
from __future__ import annotations

import numpy as np
import pytest

from fpirhc.method.optimizer import HorizonOptimizer, HorizonStatus, OptimizerSettings, solve_horizon
from fpirhc.runs.config import LATER_KEYS, ConfigError, flatten
from fpirhc.runs.provenance import run_id
from fpirhc.runs.scenarios import scenario_config

from fig9_horizon import fig9_problem  # noqa: E402 - tests/ helper
from riccati_checks import direction, exact_hessian, reduced_grad  # noqa: E402 - tests/ helper
from test_dof import _chain8, _problem_d5  # noqa: E402 - tests/ helper problems (D > 2: the sparse stage)
from test_hessian import PROBLEMS  # noqa: E402 - tests/ helper problems (coupled, chain of 3, third order)


def _shoot(hp, indefinite, tol=1e-8, iterations=100):
    return solve_horizon(hp, OptimizerSettings(rule="shooting", iterations=iterations, tol=tol, indefinite=indefinite,
                                               record_eigenvalues=False))


# ------------------------------------------------------------------------------------------------------ the key
@pytest.mark.parametrize("bad", ["lm", "", "SHIFT", 1])
def test_bad_indefinite_is_refused_in_one_line(bad):
    with pytest.raises(ConfigError) as e:
        scenario_config("fig9", **{"optimizer.indefinite": bad})
    text = str(e.value)
    assert "optimizer.indefinite" in text and "\n" not in text, text


def test_sweep_exits_2_on_a_bad_indefinite_before_anything_runs(tmp_path, capsys):
    from fpirhc.runs import sweep

    store = tmp_path / "store"
    code = sweep.main(["optimizer=shooting", "optimizer.indefinite=lm", f"store={store}"])
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "optimizer.indefinite" in lines[0], err
    assert "job(s)" not in out and not store.exists()


def test_default_indefinite_keeps_every_earlier_run_id():
    assert LATER_KEYS["optimizer.indefinite"] == "convex" == OptimizerSettings().indefinite
    for name, over in (("fig9", {}), ("fig9", {"optimizer.rule": "shooting"}), ("chain", {"plant.dof": 8})):
        cfg = scenario_config(name, **over)
        flat = flatten(cfg)
        assert flat["optimizer.indefinite"] == "convex"
        before = {k: v for k, v in flat.items() if k != "optimizer.indefinite"}  # the schema before the key existed
        assert run_id(cfg) == run_id(before)
        assert run_id(scenario_config(name, **over, **{"optimizer.indefinite": "shift"})) != run_id(cfg)


# ------------------------------------------------------------------------------------------ the shifted step
_STEP_PROBLEMS = {"coupled": PROBLEMS["coupled"], "chain8": _chain8, "d5_order3": _problem_d5}


def _indefinite_point(hp):
    """Forces where the dense exact Hessian has a clearly negative eigenvalue: F = 0 or a random F."""
    DK = hp.D * hp.K
    for F in (np.zeros(DK), np.random.default_rng(5).normal(scale=20.0 if hp.D == 2 else 0.5, size=DK),
              np.random.default_rng(6).normal(scale=5.0, size=DK)):
        F = np.ascontiguousarray(F)
        Hm = exact_hessian(hp, F)
        ev = np.linalg.eigvalsh(Hm)
        if ev.min() < -1e-6 * np.abs(ev).max():
            return F, Hm, ev
    pytest.fail("no indefinite point found")


@pytest.mark.parametrize("name", list(_STEP_PROBLEMS))
def test_shifted_step_solves_the_shifted_system_and_descends(name):
    hp = _STEP_PROBLEMS[name]()
    F, Hm, ev = _indefinite_point(hp)
    lo = -ev.min()  # > 0: H + mu I is positive definite exactly for mu > lo
    d, g = np.empty(F.size), np.empty(F.size)
    assert direction(hp.H, hp.plant.second, F, 0.0, 0.0, False, d, g, True) == -1  # the exact Hessian: refused
    assert direction(hp.H, hp.plant.second, F, 0.0, 0.5 * lo, False, d, g, True) == -1  # still indefinite
    for factor in (2.0, 10.0, 1e3):
        mu = factor * lo
        d[:] = np.nan
        assert direction(hp.H, hp.plant.second, F, 1e-8, mu, False, d, g, True) == 0
        np.testing.assert_allclose(g, reduced_grad(hp, F), rtol=1e-12, atol=1e-12 * np.abs(g).max())
        M = Hm + mu * np.eye(F.size)
        # the dense solve's and the recursion's round-off: O(eps cond(H + mu I)) of the step; cond <= (max ev + mu) /
        # (mu - lo) <= 2 max|ev| / lo + 2 here, asserted below 1e7, so eps cond < 3e-9, under the 1e-7 tolerance
        assert np.linalg.cond(M) < 1e7
        ref = np.linalg.solve(M, -g)
        np.testing.assert_allclose(d, ref, rtol=0, atol=1e-7 * np.abs(ref).max())
        assert g @ d < 0  # (H + mu I) positive definite: -g^T (H + mu I)^-1 g < 0
        # and its length: at most |g| / (mu - lo), the smallest eigenvalue of H + mu I
        assert np.linalg.norm(d) <= np.linalg.norm(g) / (mu - lo) * (1 + 1e-9)


def test_unshifted_exact_step_is_the_newton_step_at_the_minimum():
    # mu = 0 with convex False is how the default rule calls the exact model (now that mu reaches it): the Newton
    # step of the dense exact Hessian, and the margin tau only decides acceptance, never the numbers. (That the
    # default's solves did not move at all is checked against main's code outside the suite: BENCHMARKS.md, 25d.)
    for make in (PROBLEMS["coupled"], _chain8):
        hp = make()
        sol = solve_horizon(hp, OptimizerSettings(rule="shooting", iterations=60, record_eigenvalues=False))
        F = np.ascontiguousarray(hp.split(sol.x)[1].ravel())
        d0, d1, g = np.empty(F.size), np.empty(F.size), np.empty(F.size)
        assert direction(hp.H, hp.plant.second, F, 1e-8, 0.0, False, d0, g, True) == 0
        assert direction(hp.H, hp.plant.second, F, 0.0, 0.0, False, d1, g, True) == 0
        ref = np.linalg.solve(exact_hessian(hp, F), -g)
        np.testing.assert_allclose(d0, ref, rtol=0, atol=1e-7 * np.abs(ref).max())
        assert np.array_equal(d0, d1)


# ---------------------------------------------------------------------------------------------------- the solve
def _bench_horizon():
    """The bench's order-2 chain D = 8, N = 40 horizon 3 (bench/dof.py's capture), indefinite on most Newton steps."""
    from fpirhc.bench.dof import capture

    probs = capture(8, 40, 2, 2, 0.12)
    return probs[-1]


_SOLVE_PROBLEMS = {"coupled": PROBLEMS["coupled"], "fig9_N40": lambda: fig9_problem(40), "chain8": _chain8}


def _close(hp, a, b):
    """a, b at the same minimum: |F_a - F_b| <= 2 (|g_a| + |g_b|) / lambda_min(H) (the local strong convexity bound
    with a factor 2 for H's change over that ball), reduced costs to their round-off plus (|g_a|^2 + |g_b|^2) /
    lambda_min."""
    Fa, Fb = (np.ascontiguousarray(hp.split(s.x)[1].ravel()) for s in (a, b))
    ga, gb = np.linalg.norm(reduced_grad(hp, Fa)), np.linalg.norm(reduced_grad(hp, Fb))
    lam = np.linalg.eigvalsh(exact_hessian(hp, Fa)).min()
    assert lam > 0  # a strict minimum
    assert np.linalg.norm(Fa - Fb) <= 2.0 * (ga + gb) / lam
    pa, pb = hp.reduced_cost(Fa.reshape(hp.D, hp.K)), hp.reduced_cost(Fb.reshape(hp.D, hp.K))
    assert abs(pa - pb) <= 1e-12 * (1.0 + abs(pa)) + (ga ** 2 + gb ** 2) / lam


@pytest.mark.parametrize("name", list(_SOLVE_PROBLEMS))
def test_shift_reaches_tol_at_the_convex_minimum(name):
    hp = _SOLVE_PROBLEMS[name]()
    a, b = _shoot(hp, "convex"), _shoot(hp, "shift")
    assert a.status is HorizonStatus.DONE and a.grad_after <= 1e-8
    assert b.status is HorizonStatus.DONE and b.grad_after <= 1e-8
    _close(hp, a, b)


def _strict_minimum(hp, sol, tol=1e-8):
    """sol's forces are a strict local minimum of the reduced cost: the reduced gradient (rollout and adjoint,
    recomputed) within tol, the dense exact Hessian positive definite. Returns (F, reduced cost)."""
    F = np.ascontiguousarray(hp.split(sol.x)[1].ravel())
    assert np.linalg.norm(reduced_grad(hp, F)) <= tol
    assert np.linalg.eigvalsh(exact_hessian(hp, F)).min() > 0
    return F, hp.reduced_cost(F.reshape(hp.D, hp.K))


def test_on_the_bench_horizon_shift_reaches_another_strict_minimum():
    # The bench's horizon 3 (order-2 chain, D = 8, N = 40; bench/dof.py) has the exact Hessian refused for inertia
    # on most of the default's 53 Newton steps. The horizon NLP is not convex (log-tamed costs) and has several
    # minima here: 'convex' (53 steps), 'shift' (30) and IPOPT stop at three different strict minima (forces up to
    # 34 N apart; reduced costs 11422.8, 11413.9 and 11411.5). So the check is the optimality conditions of each,
    # verified with the dense exact Hessian, not agreement between them.
    hp = _bench_horizon()
    a, b = _shoot(hp, "convex"), _shoot(hp, "shift")
    assert a.status is HorizonStatus.DONE and b.status is HorizonStatus.DONE
    assert not np.array_equal(a.x, b.x)  # the rules take other steps where the exact Hessian is refused
    Fa, pa = _strict_minimum(hp, a)
    Fb, pb = _strict_minimum(hp, b)
    assert pb < pa  # measured: 11413.86 < 11422.82 (a lower minimum; not a property of the rule in general)


def test_shift_changes_the_iterates_only_where_an_exact_step_is_refused():
    # fig9's captured horizon at N = 40 from its solution's neighbourhood: positive definite all along and short
    # steps (no exact step refused, the convex model never asked), so 'shift' is 'convex' bit for bit
    hp = fig9_problem(40)
    sol = _shoot(hp, "convex")
    x0 = hp.initial_guess()
    x0[hp.D * hp.K:2 * hp.D * hp.K] = hp.split(sol.x)[1].ravel() * 0.99
    Fs = np.ascontiguousarray(x0[hp.D * hp.K:2 * hp.D * hp.K])
    assert np.linalg.eigvalsh(exact_hessian(hp, Fs)).min() > 0
    s = OptimizerSettings(rule="shooting", iterations=100, record_eigenvalues=False)
    c, e = (HorizonOptimizer(OptimizerSettings(**{**s.__dict__, "indefinite": r})).solve(hp, x0) for r in ("convex",
                                                                                                       "shift"))
    assert c.status is HorizonStatus.DONE
    assert np.array_equal(c.x, e.x) and c.iterations == e.iterations and c.grad_evals == e.grad_evals


def test_shift_matches_the_ipopt_optimum():
    pytest.importorskip("casadi")
    hp = fig9_problem()
    ref = solve_horizon(hp, OptimizerSettings(rule="ipopt"))
    sol = _shoot(hp, "shift", tol=1e-10)
    assert ref.success and sol.success
    _close(hp, sol, ref)


# --------------------------------------------------------------------------------------------- through a run
def test_the_key_reaches_the_compiled_closed_loop():
    from fpirhc.runs.simulate import build, simulate_config

    over = dict(horizon=40, T=0.12, **{"plant.dof": 8, "optimizer.rule": "shooting",
                                       "optimizer.record_eigenvalues": False})
    cfgs = {r: scenario_config("chain", **over, **{"optimizer.indefinite": r}) for r in ("convex", "shift")}
    built = {r: build(cfg).optimizer for r, cfg in cfgs.items()}
    assert built["shift"].indefinite == "shift" and built["convex"].indefinite == "convex"
    # the code the compiled kernels take, last of the shooting constants
    assert [HorizonOptimizer(built[r]).kernel_settings(8, 38, 2)[-1][-1] for r in ("convex", "shift")] == [0, 1]
    hs = {r: simulate_config(cfg).horizons for r, cfg in cfgs.items()}
    # the preset's cap is 50 Newton steps: the default needs 53 on horizon 3 (measured: not_converged there), 'shift'
    # converges on every horizon; the step counts differ where an exact step was refused
    assert (hs["shift"]["opt_status"] == "done").all()
    assert not np.array_equal(hs["convex"]["iterations"].to_numpy(), hs["shift"]["iterations"].to_numpy())
