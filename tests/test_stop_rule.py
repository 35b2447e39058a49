"""The shooting rule's stopping rule, ``optimizer.stop`` (issue 25c): 'tol' (the default, |grad Psi| <= tol) and
'stall' (also stop when |grad Psi|, within 100 tol, has not halved in 3 Newton steps: its round-off floor).

- the key: bad values refused in one line before anything runs (ConfigError; the sweep exits 2, the store untouched);
  the default keeps every earlier run id (a LATER_KEYS entry: the id is the one of the config without the key);
- 'stall' changes only *when* a solve stops, never its iterates: where tol is reached its solves are 'tol''s bit for
  bit, and where the floor lies above tol it stops at step k with status 'stalled' at exactly 'tol''s k-th iterate
  (tol's solve capped at k steps), within 100 tol, where 'tol' runs to the cap;
- the compiled closed loop and HorizonSolver carry the rule and its status.
"""
from __future__ import annotations

import numpy as np
import pytest

import fpirhc
from fpirhc.method.chains import chain_plants
from fpirhc.method.costs import HorizonCosts
from fpirhc.method.horizon import HorizonProblem
from fpirhc.method.optimizer import STALL_STEPS, HorizonSolver, HorizonStatus, OptimizerSettings, solve_horizon
from fpirhc.method.plant import free_motion
from fpirhc.runs.config import LATER_KEYS, ConfigError, flatten
from fpirhc.runs.provenance import run_id
from fpirhc.runs.scenarios import scenario_config

from fig9_horizon import fig9_problem  # noqa: E402 - tests/ helper
from test_hessian import PROBLEMS  # noqa: E402 - tests/ helper problems (coupled, chain of 3, third order)


def _shoot(hp, stop, tol=1e-8, iterations=100):
    return solve_horizon(hp, OptimizerSettings(rule="shooting", iterations=iterations, tol=tol, stop=stop,
                                               record_eigenvalues=False))


# ------------------------------------------------------------------------------------------------------ the key
@pytest.mark.parametrize("bad", ["floor", "", "TOL", 1])
def test_bad_stop_is_refused_in_one_line(bad):
    with pytest.raises(ConfigError) as e:
        scenario_config("fig9", **{"optimizer.stop": bad})
    text = str(e.value)
    assert "optimizer.stop" in text and "\n" not in text, text


def test_sweep_exits_2_on_a_bad_stop_before_anything_runs(tmp_path, capsys):
    from fpirhc.runs import sweep

    store = tmp_path / "store"
    code = sweep.main(["optimizer=shooting", "optimizer.stop=floor", f"store={store}"])
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "optimizer.stop" in lines[0], err
    assert "job(s)" not in out and not store.exists()


def test_default_stop_keeps_every_earlier_run_id():
    assert LATER_KEYS["optimizer.stop"] == "tol" == OptimizerSettings().stop
    for name, over in (("fig9", {}), ("fig9", {"optimizer.rule": "shooting"}), ("third_order", {"plant.dof": 8})):
        cfg = scenario_config(name, **over)
        flat = flatten(cfg)
        assert flat["optimizer.stop"] == "tol"
        before = {k: v for k, v in flat.items() if k != "optimizer.stop"}  # the schema before the key existed
        assert run_id(cfg) == run_id(before)
        assert run_id(scenario_config(name, **over, **{"optimizer.stop": "stall"})) != run_id(cfg)


# --------------------------------------------------------------------------------------------------- the rule
def _problem(name):
    """test_hessian's problems and fig9's captured horizon at N = 40."""
    return fig9_problem(40) if name == "fig9_N40" else PROBLEMS[name]()


@pytest.mark.parametrize("name", list(PROBLEMS) + ["fig9_N40"])
def test_stall_changes_nothing_where_tol_is_reached(name):
    hp = _problem(name)
    a, b = _shoot(hp, "tol"), _shoot(hp, "stall")
    assert a.status is HorizonStatus.DONE and a.grad_after <= 1e-8
    assert b.status is HorizonStatus.DONE and b.iterations == a.iterations
    assert np.array_equal(a.x, b.x) and a.grad_after == b.grad_after and a.grad_evals == b.grad_evals


FLOORS = [("fig9_N40", 1e-12), ("coupled", 1e-13), ("chain3", 1e-13), ("third_order", 1e-13)]
"""Problems and a tol below their round-off floor of |grad Psi| (4e-12 for fig9's horizon at N = 40, 1.3e-13 ..
2.3e-13 for the others, measured) but within 100 tol: where 'tol' cannot stop."""


@pytest.mark.parametrize("name, tol", FLOORS, ids=[n for n, _ in FLOORS])
def test_stall_stops_at_the_floor_on_tols_own_iterate(name, tol):
    hp = _problem(name)
    a, b = _shoot(hp, "tol", tol, 60), _shoot(hp, "stall", tol, 60)
    assert a.status is HorizonStatus.NOT_CONVERGED and a.iterations == 60 and a.grad_after > tol
    assert b.status is HorizonStatus.STALLED and b.success and "stalled" in b.message, b.message
    assert STALL_STEPS < b.iterations < 60 and tol < b.grad_after <= 100 * tol
    # the same iterates: 'tol' stopped at stall's step is stall's solve, bit for bit
    c = _shoot(hp, "tol", tol, b.iterations)
    assert np.array_equal(c.x, b.x) and c.grad_after == b.grad_after and c.grad_evals == b.grad_evals
    # and it is the floor: 'tol''s 45 further steps get no lower than a twentieth of it (round-off noise)
    assert a.grad_after > 0.05 * b.grad_after


def test_horizon_solver_carries_the_stall_rule():
    hp = fig9_problem(40)
    s = OptimizerSettings(rule="shooting", iterations=60, tol=1e-12, stop="stall", record_eigenvalues=False)
    hs = HorizonSolver(hp.plant, hp.costs, hp.N, hp.dt, s)
    got, want = hs.solve(hp.z0, hp.nominal), solve_horizon(hp, s)
    assert got.status is want.status is HorizonStatus.STALLED
    assert np.array_equal(got.x, want.x) and got.iterations == want.iterations


def test_closed_loop_records_stalled_horizons_as_the_reference_loop_does():
    from test_loop_kernels import _compare, _loop_for  # noqa: E402 - the compiled loop against the Python one

    over = {"optimizer.rule": "shooting", "optimizer.iterations": 60, "optimizer.tol": 1e-14, "T": 0.03}
    loop, Znom, z0 = _loop_for(scenario_config("fig9", **over, **{"optimizer.stop": "stall"}))
    res = _compare(loop, 0.03, Znom, z0)
    st = res.horizons["opt_status"]
    # fig9 at N = 6: the floor is 5e-14 .. 2e-12, so most horizons stall within 100 tol; those above run to the cap
    assert (st == "stalled").sum() > 0 and set(st) <= {"stalled", "not_converged"}
    assert res.summary["optimizer_failed"] == (st == "not_converged").sum()  # stalled: ended by the rule chosen
    loop_t, _, _ = _loop_for(scenario_config("fig9", **over))
    res_t = loop_t.run(0.03, Znom, z0)
    assert set(res_t.horizons["opt_status"]) == {"not_converged"}  # 'tol' cannot stop below the floor
    assert res.horizons["iterations"].sum() < res_t.horizons["iterations"].sum()
