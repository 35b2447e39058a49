"""The one (compiled, plant-generic) implementation of the method against the numpy oracle (tests/oracle).

The oracle is the vectorised numpy implementation the package ran before its loops were written once; it
shares none of the package's numerical code. Every plant runs through the same compiled kernels: the
paper's coupled pair, a single oscillator, a 3-chain and the third-order oscillator.
"""
import numpy as np
import pytest

import fpirhc

from oracle import horizon as OH
from oracle import loop as OL
from oracle import plant as OP
from oracle import solvers as OS

from fpirhc.method import _compile
from fpirhc.method.closed_loop import ClosedLoop
from fpirhc.method.costs import HorizonCosts
from fpirhc.method.horizon import HorizonProblem
from fpirhc.method.optimizer import ITERATIVE_RULES, HorizonOptimizer, OptimizerSettings
from fpirhc.method.plant import (TABLE1_EXACT, CoupledVanDerPol, ThirdOrderOscillator, VanDerPol, VanDerPolChain,
                                 VanDerPolParams, approximate_params, free_motion)
from fpirhc.method.tracking import TrackingSettings
from fpirhc.runs.scenarios import scenario_config
from fpirhc.runs.simulate import build

COSTS = {
    "fig9": HorizonCosts.from_params(1e-3, 8, 1e-3, 8, 1e2, 6, 1e4, 0.1),
    "mid": HorizonCosts.from_params(1e-1, 6, 2e-1, 8, 1.0, 6, 1e1, 0.1),
    "untamed": HorizonCosts.from_params(3e-1, 3, 3e-1, 4, 2.0, 2, 1.0, 0.1, tamed=False),
}
PLANTS = {
    "coupled": CoupledVanDerPol(approximate_params(TABLE1_EXACT)),
    "single": VanDerPol(),
    "chain3": VanDerPolChain(VanDerPolParams(m=(1, 2, 1.5), k=(10, 15, 12), L0=(-5, 3, 11), b=(1.2, 1.3, 1.1),
                                             a=(.4, .5, .3))),
    "third_order": ThirdOrderOscillator(),
}


def _pair(plant, N, cost, seed, dt=1e-2):
    p = PLANTS[plant]
    rng = np.random.default_rng(seed)
    args = (p, rng.normal(size=(p.order, p.dof)), rng.normal(size=(N, p.dof)), dt, COSTS[cost])
    return HorizonProblem(*args), OH.Horizon(*args), rng


def test_kernels_are_compiled():
    # the suite runs the compiled code; FPIRHC_NUMBA=0 runs the same functions interpreted
    assert _compile.ENABLED
    assert hasattr(PLANTS["coupled"].function, "address") and hasattr(PLANTS["third_order"].function, "address")


@pytest.mark.parametrize("plant", PLANTS)
def test_plant_response_partials_force_equal_oracle(plant):
    p = PLANTS[plant]
    rng = np.random.default_rng(0)
    z, F = rng.normal(size=(5, p.order, p.dof)), rng.normal(size=(5, p.dof))
    np.testing.assert_allclose(p.response(z, F), OP.response(p, z, F), rtol=1e-13, atol=1e-13)
    for got, want in zip(p.partials(z, F), OP.partials(p, z, F)):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(p.force(z[0], F[0]), OP.force(p, z[0], F[0]), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("cost", COSTS)
@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("N", [5, 6, 20])
def test_grad_cost_residuals_equal_oracle(plant, cost, N):
    hp, ref, rng = _pair(plant, N, cost, N)
    X = hp.initial_guess() + 0.1 * rng.normal(size=(5, hp.nx))
    want = ref.grad(X)
    np.testing.assert_allclose(hp.grad(X), want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    np.testing.assert_allclose(hp.grad(X[0]), want[0], rtol=1e-12, atol=1e-12 * np.abs(want).max())
    np.testing.assert_allclose(hp.cost(X), ref.cost(X), rtol=1e-13)
    assert hp.cost(X[0]) == pytest.approx(float(ref.cost(X[0])), rel=1e-13)
    np.testing.assert_allclose(hp.psi(X), ref.psi(X), rtol=1e-12, atol=1e-12 * np.abs(ref.psi(X)).max())


@pytest.mark.parametrize("cost", COSTS)
@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("N", [5, 6, 20])
def test_feasible_point_and_reduced_cost_equal_oracle(plant, cost, N):
    hp, ref, rng = _pair(plant, N, cost, N + 1)
    p = PLANTS[plant]
    F = rng.normal(size=(p.dof, hp.K))
    for polish in (False, True):
        want = ref.feasible_point(F, polish=polish)
        got = hp.feasible_point(F, polish=polish)
        (qg, Fg, lg), (qw, Fw, lw) = hp.split(got), ref.split(want)
        for g, w in ((qg, qw), (lg, lw)):
            np.testing.assert_allclose(g, w, rtol=1e-10, atol=1e-12 * np.abs(w).max())
        # polishing adds (dr/dF)^-1 c, c the residual's round-off (~ eps |S| |q|): F agrees to that level
        inv_b = 1.0 / np.abs(p.partials(np.zeros((p.order, p.dof)), np.zeros(p.dof))[1]).max()
        atol = 10 * np.finfo(float).eps * np.abs(hp.S).max() * max(1.0, np.abs(qw).max()) * max(1.0, inv_b)
        np.testing.assert_allclose(Fg, Fw, rtol=0, atol=atol if polish else 0.0)
    assert hp.reduced_cost(F) == pytest.approx(float(ref.reduced_cost(F)), rel=1e-12)
    np.testing.assert_allclose(hp.estimate(F), ref.estimate(F), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(hp.rollout(np.stack([F, 2 * F])), ref.rollout(np.stack([F, 2 * F])), rtol=1e-13,
                               atol=1e-13)
    q = ref.rollout(F)
    np.testing.assert_allclose(hp.multipliers(q, F), ref.multipliers(q, F), rtol=1e-10,
                               atol=1e-12 * np.abs(ref.multipliers(q, F)).max())


@pytest.mark.parametrize("plant", PLANTS)
@pytest.mark.parametrize("mode", ["full", "coloured"])
def test_jacobian_equals_oracle_forward_difference(plant, mode):
    hp, ref, rng = _pair(plant, 12, "mid", 4)
    x = hp.initial_guess() + 0.1 * rng.normal(size=hp.nx)
    from fpirhc.method.jacobian import coloring

    J, ne = hp.jacobian(x, 1e-6, mode=mode)
    Jo, no = OH.forward_difference(ref.grad, x, 1e-6, None if mode == "full" else coloring(hp.D, hp.K, hp.n))
    assert ne == no
    # forward differences divide the round-off of two gradients by the step
    np.testing.assert_allclose(J, Jo, rtol=0, atol=1e-7 * np.abs(Jo).max())


@pytest.mark.parametrize("rule", ITERATIVE_RULES)
@pytest.mark.parametrize("jacobian", ["full", "coloured"])
@pytest.mark.parametrize("N", [6, 12])
def test_step_rules_equal_the_oracle_loop(rule, jacobian, N):
    exact = CoupledVanDerPol(TABLE1_EXACT)
    _, Z, _ = free_motion(exact, T=1.0)
    z0 = Z[700].copy()
    z0[0] += 0.01
    args = (PLANTS["coupled"], z0, Z[700:700 + N, 0], 1e-3, COSTS["mid"])
    hp, ref = HorizonProblem(*args), OH.Horizon(*args)
    s = OptimizerSettings(rule=rule, iterations=12, jacobian_every=5, jacobian=jacobian)
    a = HorizonOptimizer(s).solve(hp)
    b = OS.solve_rule(ref, s)
    assert (a.status.value, a.iterations, a.grad_evals) == (b["status"], b["iterations"], b["evals"])
    assert a.grad_before == pytest.approx(b["grad_before"], rel=1e-12)
    # forward differences at dx = 1e-10 amplify round-off differences; the iterates still agree closely.
    # Where a rule reaches the round-off floor of |grad Psi| (about 1e-10 on this grid, OptimizerSettings.tol)
    # the last digits of |grad Psi| are that round-off: compared to it in absolute terms
    assert a.grad_after == pytest.approx(b["grad_after"], rel=1e-5, abs=1e-10)
    np.testing.assert_allclose(a.x, b["x"], rtol=1e-6, atol=1e-8 * np.abs(b["x"]).max())
    if b["J"] is None:  # the gradient rule estimates no Jacobian
        assert a.eigenvalues is None and rule == "gradient"
        return
    ev = np.linalg.eigvalsh(b["J"].T @ b["J"])
    np.testing.assert_allclose(a.eigenvalues, ev, rtol=1e-5, atol=1e-6 * ev.max())


@pytest.mark.parametrize("plant, N", [("coupled", 6), ("coupled", 20), ("chain3", 8), ("third_order", 9)])
def test_shooting_equals_the_oracle_loop(plant, N):
    p = PLANTS[plant]
    rng = np.random.default_rng(N)
    if plant == "coupled":
        exact = CoupledVanDerPol(TABLE1_EXACT)
        _, Z, _ = free_motion(exact, T=1.0)
        z0 = Z[700].copy()
        z0[0] += [1.0, -0.5]
        args, cost = (p, z0, Z[700:700 + N, 0], 1e-3, COSTS["fig9"]), "fig9"
    else:
        args, cost = (p, 0.3 * rng.normal(size=(p.order, p.dof)), 0.3 * rng.normal(size=(N, p.dof)), 1e-2,
                      COSTS["mid"]), "mid"
    hp, ref = HorizonProblem(*args), OH.Horizon(*args)
    # the oracle implements the forward-difference Hessian (the exact one: tests/test_hessian.py)
    s = OptimizerSettings(rule="shooting", hessian="fd", iterations=30, tol=1e-10 if cost == "fig9" else 1e-9)
    fast, slow = HorizonOptimizer(s).solve(hp), OS.solve_shooting(ref, s)
    assert fast.success and slow["status"] == "done"
    # the same iteration to round-off: the line-search and Hessian-shift decisions agree
    assert abs(fast.iterations - slow["iterations"]) <= 1
    assert fast.cost == pytest.approx(float(ref.cost(slow["x"])), rel=1e-10)
    np.testing.assert_allclose(hp.split(fast.x)[1], ref.split(slow["x"])[1], rtol=0, atol=1e-6)
    assert fast.grad_after <= s.tol and fast.grad_evals > 0


@pytest.mark.parametrize("plant", PLANTS)
def test_free_motion_equals_oracle_euler(plant):
    p = PLANTS[plant]
    z0 = np.random.default_rng(3).normal(size=(p.order, p.dof))
    t, Z, R = free_motion(p, T=0.5, dt=1e-3, z0=z0)
    t2, Z2, R2 = OP.free_motion(p, T=0.5, dt=1e-3, z0=z0)
    np.testing.assert_array_equal(t, t2)
    np.testing.assert_allclose(Z, Z2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(R, R2, rtol=1e-12, atol=1e-12 * np.abs(R2).max())


def _compare_loops(exact, model, costs, opt, trk, N, dt, T, z0=None):
    """The package's closed loop against the oracle's, step by step.

    The oracle solves each of its horizons with the package's optimizer, so that the comparison isolates the
    loop, the tracker, the estimate and the plants (the solvers are compared above). "Equal to round-off" over
    a closed loop means: no further apart than the oracle is from itself when its initial state moves by one
    rounding error (q1 + eps max(1, |q1|)); the loop's own sensitivity, measured here, is the tolerance
    (times 10, and at least 1e-12 of each signal's scale).
    """
    _, Z, _ = free_motion(exact, T + (N + 1) * dt, dt)
    z0 = np.array(Z[0] if z0 is None else z0, float)
    res = ClosedLoop(exact, model, costs, opt, trk, N, dt, 1e3).run(T, Z, z0)
    optimizer = HorizonOptimizer(opt)

    def solver(h):
        return optimizer.solve(HorizonProblem(model, h.z0, h.nominal, h.dt, costs)).x

    ref = OL.run(exact, model, costs, opt, trk, N, dt, 1e3, T, Z, z0, solver=solver)
    z1 = z0.copy()
    z1[0, 0] += np.finfo(float).eps * max(1.0, abs(z1[0, 0]))
    ref1 = OL.run(exact, model, costs, opt, trk, N, dt, 1e3, T, Z, z1, solver=solver)
    assert res.status.value == ref["status"]
    n = min(len(ref["z"]), len(ref1["z"]))
    assert len(res.steps) == len(ref["z"]) > 0
    for key in ("z", "r", "r_des", "r_def", "F", "q_track"):
        want, other = (ref[key][:, 0], ref1[key][:n, 0]) if key == "z" else (ref[key], ref1[key][:n])
        name = "q" if key == "z" else key
        for j in range(model.dof):
            got = res.steps[f"{name}{j + 1}"].to_numpy()
            finite = np.isfinite(want[:, j])
            scale = max(1.0, float(np.abs(want[finite, j]).max())) if finite.any() else 1.0
            sensitivity = np.nan_to_num(np.abs(other[:, j] - want[:n, j]), nan=0.0, posinf=0.0).max()
            atol = max(10.0 * sensitivity, 1e-12 * scale)
            np.testing.assert_allclose(got, want[:, j], rtol=0, atol=atol, err_msg=f"{name}{j + 1}")
    return res


@pytest.mark.parametrize("scenario, overrides", [
    ("fig9", {}), ("fig5", {}), ("fig5_nonadaptive", {}), ("fig4", {}),
    ("fig9", {"tracking.t_switch": 0.0}), ("fig9", {"tracking.integral_from": "start", "tracking.sign": 1.0}),
    ("fig9", {"optimizer.rule": "newton"}),  # diverges in the first horizon: the same step
    ("fig9", {"tracking.integral_from": "start"}),
])
def test_closed_loop_equals_the_oracle_loop(scenario, overrides):
    cfg = scenario_config(scenario, T=1.2, **{"optimizer.record_eigenvalues": False, **overrides})
    c = build(cfg)
    res = _compare_loops(c.exact, c.model, c.costs, c.optimizer, c.tracking, cfg.horizon, cfg.dt, cfg.T)
    # undamped newton overflows on fig9; the deformation sign as printed (+1) diverges (DESIGN.md 3)
    bad = overrides.get("optimizer.rule") == "newton" or overrides.get("tracking.sign") == 1.0
    assert res.status.value == ("diverged" if bad else "ok")


@pytest.mark.parametrize("plant", ["third_order", "chain3"])
def test_closed_loop_of_other_plants_equals_the_oracle_loop(plant):
    # the same compiled loops for a third-order plant and a chain of three, against the oracle
    p = PLANTS[plant]
    if plant == "third_order":
        exact, model = ThirdOrderOscillator(), ThirdOrderOscillator(m=1.2, k=1.8, c=2.5)
    else:
        exact = p
        model = VanDerPolChain(approximate_params(p.params, dict(m=(0.9, 1.1, 1.0), k=(1.1, 0.9, 1.0))))
    z0 = np.full((exact.order, exact.dof), 0.05)
    for rule in ("transpose", "shooting"):
        opt = OptimizerSettings(rule=rule, iterations=5, record_eigenvalues=False, hessian="fd")
        res = _compare_loops(exact, model, COSTS["mid"], opt, TrackingSettings(t_switch=0.1), 7, 1e-3, 0.3, z0)
        assert res.status.value == "ok"


@pytest.mark.parametrize("p", [0.0, 1.0, 5.0, 8.0, 0.44, 1.2, 7.5])
def test_ipow_equals_power(p):
    u = np.array([0.0, 1e-3, 0.37, 1.0, 2.5, 1e3])
    got = np.array([_compile.ipow(v, p) for v in u])
    np.testing.assert_allclose(got, u ** p, rtol=1e-14, atol=0)


def test_uncompiled_mode_runs_the_same_code(tmp_path):
    # FPIRHC_NUMBA=0: the same functions, interpreted (for debugging), give the compiled numbers
    import json
    import os
    import subprocess
    import sys

    code = ("import json, fpirhc; from fpirhc.method import _compile; "
            "r = fpirhc.simulate('fig9', T=0.02); "
            "print(json.dumps([_compile.ENABLED, r.steps['q1'].tolist(), r.steps['F1'].tolist()]))")
    env = {**os.environ, "FPIRHC_NUMBA": "0"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    enabled, q1, F1 = json.loads(out.stdout.strip().splitlines()[-1])
    import fpirhc

    r = fpirhc.simulate("fig9", T=0.02)
    assert enabled is False
    np.testing.assert_allclose(q1, r.steps["q1"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(F1, r.steps["F1"], rtol=1e-9, atol=1e-9 * np.abs(r.steps["F1"]).max())


_WARM_CHECK = """
import json, fpirhc
from fpirhc.method import _hessian_kernels, _horizon_kernels, _loop_kernels, _riccati_kernels, _solver_kernels
from fpirhc.method import costs, deformation, kinematics, plant, tracking
from fpirhc.method.warmup import warm_up
mods = (_horizon_kernels, _solver_kernels, _hessian_kernels, _riccati_kernels, _loop_kernels, costs, deformation,
        kinematics, plant, tracking)
disp = {m.__name__ + '.' + n: f for m in mods for n, f in vars(m).items() if hasattr(f, 'overloads')}
seconds = warm_up()
before = {k: len(f.overloads) for k, f in disp.items()}
for rule in ('transpose', 'newton', 'lm', 'gradient', 'newton_bounded', 'shooting'):
    for mode in ('track', 'direct'):
        fpirhc.simulate('fig9', T=0.02, **{'optimizer.rule': rule, 'tracking.mode': mode})
fpirhc.simulate('fig9', T=0.02, **{'tracking.target': 'nominal'})
after = {k: len(f.overloads) for k, f in disp.items()}
print(json.dumps([seconds, len(disp), before['fpirhc.method._loop_kernels.run_horizons'],
                  {k: [before[k], after[k]] for k in disp if before[k] != after[k]}]))
"""


def test_warm_up_compiles_every_kernel_a_run_reaches():
    # in a fresh process: after warm_up no run of any rule or controller compiles or loads a further kernel, so
    # a worker started after the warm-up finds everything in the on-disk cache the warm-up filled
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _WARM_CHECK], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    seconds, n, loop_overloads, missed = json.loads(out.stdout.strip().splitlines()[-1])
    # from the cache only the kernels called from Python load (their callees are inside them): above all the
    # compiled closed loop, in its one overload
    assert seconds > 0 and n > 20 and loop_overloads == 1
    assert missed == {}, missed
