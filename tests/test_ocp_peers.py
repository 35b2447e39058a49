"""Issue 26: the OCP form the peers solve, FATROP against IPOPT, the thin call path, acados reported as skipped.

Nothing here needs acados' Python 3.12 environment: its absence and a failing worker are tested as skips; the
worker itself is exercised only where that environment exists (never in CI)."""
from __future__ import annotations

import numpy as np
import pytest

from fpirhc.bench import acados_peer, fatrop, ocp_form, ocp_peers
from fpirhc.method import _ipopt
from fpirhc.method.optimizer import SOLVER_SETTINGS, HorizonSolver, OptimizerSettings, solve_horizon

from fig9_horizon import COSTS9, MODEL, fig9_problem

needs_casadi = pytest.mark.skipif(not _ipopt.available(), reason="casadi not installed")
needs_fatrop = pytest.mark.skipif(not fatrop.available(), reason="CasADi without the FATROP plugin")


@needs_casadi
@pytest.mark.parametrize("N", [6, 10])
def test_ocp_form_is_the_horizon_problem(N):
    """Rolled out stage by stage, the OCP's states are fpirhc's rollout and its costs sum to the reduced cost (an
    independent evaluation: CasADi's expressions against the compiled kernels)."""
    ca = _ipopt.ca
    hp = fig9_problem(N)
    D, K = hp.D, hp.K
    F = np.random.default_rng(N).normal(scale=200.0, size=(D, K))
    x, u = ca.SX.sym("x", 2 * D), ca.SX.sym("u", D)
    ps, pt = ca.SX.sym("p", D + 1), ca.SX.sym("pt", 2 * D)
    step = ca.Function("f", [x, u], [ocp_form.dynamics(MODEL.params, hp.dt, x, u, D)])
    lc = ca.Function("l", [x, u, ps], [ocp_form.stage_cost(COSTS9, x, u, ps, D)])
    lt = ca.Function("m", [x, pt], [ocp_form.terminal_cost(COSTS9, hp.dt, x, pt, D)])
    Ps, Pt = ocp_form.stage_parameters(hp.nominal, D)
    xs = [hp.z0.ravel()]
    cost = 0.0
    for k in range(K):
        cost += float(lc(xs[k], F[:, k], Ps[k]))
        xs.append(np.asarray(step(xs[k], F[:, k])).ravel())
    cost += float(lt(xs[K], Pt))
    pts = np.array([s[:D] for s in xs] + [xs[K][:D] + hp.dt * xs[K][D:]])  # P(0..N-1)
    assert np.allclose(pts[2:].T, hp.rollout(F), rtol=0, atol=1e-12)
    assert cost == pytest.approx(hp.reduced_cost(F), rel=1e-12)
    # the start point's states are the points (q(t), q(t) + dt q'(t), nominal) and their differences
    S = ocp_form.initial_states(hp.z0, hp.nominal, hp.dt)
    assert np.allclose(S[0], hp.z0.ravel()) and np.allclose(S[2:, :D], hp.nominal[2:K + 1])
    assert np.array_equal(ocp_form.forces(F.T), F)


@needs_fatrop
@pytest.mark.parametrize("N", [6, 20])
def test_fatrop_reaches_the_optimum_ipopt_and_shooting_find(N):
    """FATROP's forces zero fpirhc's grad Psi (rolled out, lambda from the adjoint) and are shooting's optimum."""
    hp = fig9_problem(N)
    fh = fatrop.FatropHorizon(MODEL, COSTS9, N, hp.dt, tol=1e-11)
    sol = fh.solve(hp.z0, hp.nominal)
    assert sol["success"], sol["status"]
    x = hp.feasible_point(sol["F"])
    g0 = np.linalg.norm(hp.grad(hp.initial_guess()))
    assert np.linalg.norm(hp.grad(x)) < 1e-7 * g0
    own = solve_horizon(hp, OptimizerSettings(rule="shooting", iterations=100, tol=1e-10, record_eigenvalues=False))
    _, F_own, _ = hp.split(own.x)
    assert float(hp.cost(x)) == pytest.approx(own.cost, rel=1e-8)
    assert np.abs(sol["F"] - F_own).max() < 1e-4  # N; forces of order 1e2-1e3
    ip = _ipopt.IpoptHorizon(MODEL, COSTS9, N, hp.dt, tol=1e-10, warm_start=False).solve(hp)
    assert np.abs(ip["w"][hp.D * hp.K:].reshape(hp.D, hp.K) - sol["F"]).max() < 1e-4


def test_horizon_solver_is_solve_horizon_bit_for_bit():
    hp = fig9_problem(10)
    z0, nom = hp.z0.copy(), hp.nominal.copy()
    hs = HorizonSolver(MODEL, COSTS9, 10, hp.dt)
    a, b = hs.solve(hp.z0, hp.nominal), solve_horizon(hp, SOLVER_SETTINGS)
    assert np.array_equal(a.x, b.x) and a.iterations == b.iterations and a.status is b.status
    assert a.grad_before == b.grad_before and a.grad_after == b.grad_after and a.cost == b.cost
    assert np.array_equal(hp.z0, z0) and np.array_equal(hp.nominal, nom)  # the caller's arrays are not written
    other = fig9_problem(10, k=500)  # another state and window, then back: nothing of the first solve is kept
    assert np.array_equal(hs.solve(other.z0, other.nominal).x, solve_horizon(other, SOLVER_SETTINGS).x)
    assert np.array_equal(hs.solve(hp.z0, hp.nominal).x, a.x)
    # one step is the kernel with one Newton step, from any iterate
    start = hp.initial_guess()
    one = hs.step(hp.z0, hp.nominal, start)
    ref = solve_horizon(hp, OptimizerSettings(rule="shooting", iterations=1, record_eigenvalues=False), start)
    assert one.iterations == 1 and np.array_equal(one.x, ref.x)
    with pytest.raises(ValueError, match="nominal shape"):
        hs.solve(hp.z0, hp.nominal[:-1])
    with pytest.raises(ValueError, match="rule='shooting'"):
        HorizonSolver(MODEL, COSTS9, 10, hp.dt, OptimizerSettings(rule="lm"))


def test_problem_reset_leaves_a_problem_built_on_caller_arrays_alone():
    hp = fig9_problem(6)
    nom = hp.nominal  # the problem was built on this array (as_c keeps a C-contiguous float64 array)
    before = nom.copy()
    other = fig9_problem(6, k=300)
    hp.reset(other.z0, other.nominal)
    assert np.array_equal(nom, before)
    assert np.array_equal(hp.grad(hp.initial_guess()), other.grad(other.initial_guess()))


def test_missing_acados_environment_is_a_skip(tmp_path, monkeypatch):
    monkeypatch.setenv("FPIRHC_ACADOS_ENV", str(tmp_path / "nowhere"))
    with pytest.raises(acados_peer.PeerUnavailable, match="no acados environment"):
        acados_peer.find_env(create=False)
    out = dict(targets={})
    hp = fig9_problem(6)
    logs = []
    sec = ocp_peers._run_acados(out | {"acados_ratio": {"6": None}}, {6: [hp]}, [6], ocp_peers.QUICK, 1, None,
                                logs.append, False, 6, 0.01)
    assert sec["skipped"] is True and "no acados environment" in sec["reason"]
    assert any("acados skipped" in m for m in logs)


def test_failing_worker_is_a_skip(tmp_path):
    """A worker that fails (here an interpreter that exits 1) is reported with its last lines, not raised."""
    fake = tmp_path / "python"
    fake.write_text("#!/bin/sh\necho 'boom from the fake worker'\nexit 1\n")
    fake.chmod(0o755)
    with pytest.raises(acados_peer.PeerUnavailable, match="exit 1.*boom"):
        acados_peer.run_worker({"x": 1}, fake, tmp_path)


def test_verdicts_and_tables_of_a_skipped_section():
    out = dict(acados_ratio={"6": None}, fatrop_ratio={"6": 7.0}, horizon_call_overhead_us=12.0,
               ocp_peers=dict(call_path={}, fatrop=dict(skipped=True, reason="r1"), acados=dict(skipped=True, reason="r2"),
                              closed_loop={}))
    v = ocp_peers.verdicts(out)
    assert v == {"acados_ratio": None, "fatrop_ratio": True, "horizon_call_overhead_us": True}
    titles = [t for t, _, _ in ocp_peers.tables(out)]
    assert "FATROP" in titles and "acados" in titles and "targets (issue 26)" in titles


@pytest.mark.skipif(not acados_peer.env_dir().joinpath("bin", "python").exists(),
                    reason="acados' Python 3.12 environment not created (python -m fpirhc.bench --peers acados)")
def test_acados_worker_reaches_shootings_optimum():
    """Where the environment exists: acados' converged SQP on one horizon is fpirhc's optimum."""
    python, site = acados_peer.find_env()
    hp = fig9_problem(6)
    job = acados_peer.job_spec({6: [hp]}, MODEL, MODEL, COSTS9, hp.dt, 1, 1e-8, 1e-11, ["MIRROR"],
                               ["MERIT_BACKTRACKING"], rti=False)
    res = acados_peer.run_worker(job, python, site, timeout=900)
    row = res["horizons"]["6"]["sqp"]["MIRROR"]["globalization"]["MERIT_BACKTRACKING"][0]
    assert row["status"] == 0
    F = np.array(row["F_tight"])
    own = solve_horizon(hp, OptimizerSettings(rule="shooting", iterations=100, tol=1e-10, record_eigenvalues=False))
    assert float(hp.cost(hp.feasible_point(F))) == pytest.approx(own.cost, rel=1e-8)


def test_unknown_peer_is_a_one_line_error():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "fpirhc.bench", "--peers", "fatrop,snopt"], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 2 and "--peers: unknown peer(s) snopt" in out.stderr
