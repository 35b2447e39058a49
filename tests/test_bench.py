"""The benchmark harness: runs in its tiny configuration, output schema and sanity (never its speed)."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from fpirhc.method import _ipopt

from fpirhc.bench import harness as bench
from fpirhc.bench import ocp_peers, peer
from fpirhc.method.horizon import HorizonProblem


def _pos(v):
    return isinstance(v, (int, float)) and math.isfinite(v) and v > 0


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """One subprocess run of ``python -m fpirhc.bench --quick --json``: (json dict, stdout).

    On a machine with a cold kernel cache this run compiles most of the kernels (its warm-up, the peer
    section's solvers): 238 s were measured on a 2-core machine, so the timeout, a guard against a hang, is
    generous."""
    path = tmp_path_factory.mktemp("bench") / "bench.json"
    out = subprocess.run([sys.executable, "-m", "fpirhc.bench", "--quick", "--json", str(path)],
                         capture_output=True, text=True, timeout=1200)
    assert out.returncode == 0, out.stderr[-2000:]
    with open(path) as f:
        return json.load(f), out.stdout


@pytest.mark.slow
def test_quick_run_schema(quick):
    data, stdout = quick
    for key in ("ipopt_ratio", "real_time_factor", "steps_per_second", "machine", "horizon", "ipopt",
                "closed_loop", "sweep", "sweep_speedup", "growth", "verdicts", "settings",
                "sweep_main_job_speedup", "sweep_main_job_efficiency", "cached_rerun_seconds", "store_read_seconds",
                "dof", "ipopt_ratio_dof"):
        assert key in data, key
    # issue 12: store reads per store size and read kind (quick: stores of 100 and 300 runs)
    s = data["store_read_seconds"]
    assert sorted(s, key=int) == ["100", "300"]
    for n in s:
        for kind in ("runs", "runs_where", "steps_100", "compact", "runs_uncompacted"):
            assert _pos(s[n][kind]), (n, kind)
        d = data["store"]["details"][n]
        assert d["n_runs"] == int(n) == d["index_rows"] and d["n_where"] == min(100, int(n) // 4)
        assert d["n_steps_runs"] == d["n_where"] and d["n_steps_rows"] == d["n_where"] * data["store"]["steps_rows"]
    # the main job and the cached rerun go through python -m fpirhc.sweep: not in --quick (joblib sweep)
    assert data["sweep_main_job_speedup"] is None and data["cached_rerun_seconds"] is None
    for k in ("sweep_speedup_issue12", "store_read_runs_10000", "cached_rerun_seconds"):
        assert k in data["verdicts"] and k in data["targets"]
    m = data["machine"]
    assert m["cpu_count"] >= 1 and 1 <= m["affinity_cores"] <= m["cpu_count"]
    assert m["python"] and m["numpy"]
    # the host-speed probe at both ends, and in the machine line: a fig9 T = 0.3 s loop is milliseconds
    assert 0.5 < m["reference_loop_ms"] < 500 and 0.5 < m["reference_loop_ms_end"] < 500
    assert "host speed (a fig9 T = 0.3 s loop)" in stdout
    assert data["quick"] is True
    assert sorted(data["horizon"], key=int) == ["6", "10"]
    assert set(data["ipopt_ratio"]) == {"6", "10"}
    assert "fpirhc per horizon" in stdout and "closed loop" in stdout


@pytest.mark.slow
def test_only_runs_the_sections_asked_for(tmp_path):
    path = tmp_path / "only.json"
    out = subprocess.run([sys.executable, "-m", "fpirhc.bench", "--quick", "--only", "store", "--json", str(path)],
                         capture_output=True, text=True, timeout=1200)
    assert out.returncode == 0, out.stderr[-2000:]
    data = json.loads(path.read_text())
    assert data["sections"] == ["store"] and data["horizon"] == {} and data["closed_loop"] is None
    assert data["sweep"]["skipped"] is True and data["ipopt"]["skipped"] is True
    assert _pos(data["store_read_seconds"]["300"]["runs"])
    assert "store reads" in out.stdout and "closed loop (fig9 preset)" not in out.stdout
    bad = subprocess.run([sys.executable, "-m", "fpirhc.bench", "--only", "stor"], capture_output=True, text=True)
    assert bad.returncode == 2 and "unknown section(s) stor" in bad.stderr


def test_main_job_numbers_and_verdicts():
    """Efficiency = measured / ideal, ideal = min(2, total / longest), from given job times (no timing here)."""
    from fpirhc.bench import sweep_bench
    assert sweep_bench.ideal_speedup([1.0, 1.0, 1.0, 1.0]) == 2.0
    assert sweep_bench.ideal_speedup([3.0, 1.0, 0.5]) == pytest.approx(4.5 / 3.0)  # one job dominates
    out = dict(sweep_speedup=1.9, sweep_main_job_efficiency=0.85, cached_rerun_seconds=1.2)
    assert sweep_bench.verdicts(out) == {"sweep_speedup_issue12": True, "sweep_main_job_efficiency": False,
                                         "cached_rerun_seconds": True}
    assert sweep_bench.verdicts({}) == {k: None for k in sweep_bench.TARGETS}
    from fpirhc.bench import store_bench
    v = store_bench.verdicts({"10000": dict(runs=0.4, runs_where=0.5, steps_100=1.0)})
    assert v == {"store_read_runs_10000": True, "store_read_where_10000": False, "store_read_steps_100_of_10000": True}


@pytest.mark.slow
def test_quick_run_horizon_numbers(quick):
    data, _ = quick
    for N, h in data["horizon"].items():
        assert h["nx"] == 3 * 2 * (int(N) - 2)
        for key in ("grad_time", "jacobian_full_time", "jacobian_coloured_time", "grad_before"):
            assert _pos(h[key]), (N, key, h[key])
        assert h["jacobian_full_evals"] == h["nx"]
        assert 1 <= h["jacobian_coloured_evals"] <= h["nx"]
        for p in h["problems"]:  # the recreated problem is the one the closed loop solved
            assert p["reconstruction_error"] < 1e-9
        for rule in ("transpose", "newton", "lm"):
            r = h["rules"][rule]
            assert len(r["statuses"]) == len(h["problems"])
            if all(s != "error" for s in r["statuses"]):
                assert _pos(r["time"]) and _pos(r["grad_after"]), (N, rule)
        # lm at the paper's settings lowers |grad Psi| on these problems (a sanity check of the problems)
        assert h["rules"]["lm"]["grad_after"] < h["grad_before"]
        # the shooting rule converges: every problem done at |grad Psi| <= its default tol
        sh = h["rules"]["shooting"]
        assert sh["statuses"] == ["done"] * len(h["problems"])
        assert all(g <= bench.SHOOTING_TOL for g in sh["grads_after"])


@pytest.mark.slow
def test_quick_run_closed_loop_and_sweep(quick):
    data, _ = quick
    cl = data["closed_loop"]
    assert _pos(cl["wall"]) and cl["n_steps"] > 0
    assert math.isclose(data["real_time_factor"], cl["T"] / cl["wall"], rel_tol=1e-9)
    assert math.isclose(data["steps_per_second"], cl["n_steps"] / cl["wall"], rel_tol=1e-9)
    assert cl["n_steps"] == round(cl["T"] / 1e-3) // (cl["horizon"] - 2) * (cl["horizon"] - 2)
    sw = data["sweep"]
    assert sw["jobs"] == 6 and sw["method"] in ("joblib", "fpirhc.sweep")
    assert _pos(sw["wall_1"]) and _pos(sw["wall_2"])
    assert math.isclose(data["sweep_speedup"], sw["wall_1"] / sw["wall_2"], rel_tol=1e-9)


@pytest.mark.slow
def test_quick_run_ipopt_part(quick):
    data, _ = quick
    ip = data["ipopt"]
    if not _ipopt.available():
        assert ip["skipped"] is True and "casadi" in ip["reason"]
        assert all(v is None for v in data["ipopt_ratio"].values())
        return
    assert ip["skipped"] is False
    for N, r in data["ipopt_ratio"].items():
        e = ip[N]
        assert _pos(e["time"]) and _pos(e["build_time"]) and _pos(e["fpirhc_matched_time"])
        assert math.isclose(r, e["time"] / e["fpirhc_matched_time"], rel_tol=1e-9)
        assert all(s == "Solve_Succeeded" for s in e["statuses"])
        # IPOPT's solution makes grad Psi (nearly) vanish with lambda = +lam_g: CasADi's f + lam_g^T g
        assert e["lambda_sign"] == [1]
        assert e["grad"] < 1e-3 * data["horizon"][N]["grad_before"]
        for p in e["problems"]:
            assert p["residual_norm"] < 1e-6
            # the matched candidate is at or below IPOPT's |grad Psi| when it says matched
            m = p["match"]
            assert m["matched"] == (m["grad"] <= p["grad"])
            assert p["fpi_match"] is None or p["fpi_match"]["rule"] in bench.MATCH_RULES


@pytest.mark.slow
def test_quick_run_issue11_keys(quick):
    """The issue-11 section: do-mpc per N, the shooting closed loop, the growth exponent, the targets."""
    data, stdout = quick
    for key in ("dompc_ratio", "shooting_growth_exponent", "real_time_factor_shooting", "real_time_factor_exact_jacobian",
                "peer"):
        assert key in data, key
    assert set(data["dompc_ratio"]) == {"6", "10"}
    sec = data["peer"]
    assert sec["long"] == {}  # N = 100 only in the full run
    lo, hi = data["horizon"]["6"]["rules"]["shooting"]["time"], data["horizon"]["10"]["rules"]["shooting"]["time"]
    assert math.isclose(data["shooting_growth_exponent"], math.log(hi / lo) / math.log(10 / 6), rel_tol=1e-9)
    cl = sec["closed_loop"]
    assert cl["shooting"]["rule"] == "shooting" and cl["shooting"]["status"] == "ok"
    assert math.isclose(data["real_time_factor_shooting"], cl["shooting"]["T"] / cl["shooting"]["wall"], rel_tol=1e-9)
    exact = cl["paper_exact_J"]
    assert math.isclose(data["real_time_factor_exact_jacobian"], exact["T"] / exact["wall"], rel_tol=1e-9)
    for k in peer.TARGETS:
        assert k in data["targets"] and k in data["verdicts"]
    assert "targets (issue 11)" in stdout
    if sec["skipped"]:
        assert all(v is None for v in data["dompc_ratio"].values()) and "dompc" not in cl
        return
    assert sec["dompc_version"] == "5.1.2"
    for N, r in data["dompc_ratio"].items():
        e = sec["dompc"][N]
        assert _pos(e["time"]) and _pos(e["fpirhc_matched_time"]) and e["matched"]
        assert math.isclose(r, e["time"] / e["fpirhc_matched_time"], rel_tol=1e-9)
        assert all(s == "Solve_Succeeded" for s in e["statuses"])
        assert e["same_minimum"] + e["distinct_minima"] == len(e["problems"])
        for p in e["problems"]:
            # do-mpc's forces, rolled out by fpirhc, are feasible and nearly stationary for fpirhc's Psi
            assert p["grad"] < 1e-3 * data["horizon"][N]["grad_before"]
            if p["same_minimum"]:
                assert p["force_difference"] == pytest.approx(0.0, abs=1e-4)  # N, both sides converged tightly
    d = cl["dompc"]
    assert _pos(d["wall"]) and d["horizons"] == round(d["T"] / 1e-3) // 4


@pytest.mark.slow
def test_quick_run_issue26_keys(quick):
    """The issue-26 section: the call path at N = 6, FATROP per N (when CasADi has it), acados skipped in --quick."""
    data, stdout = quick
    for key in ("acados_ratio", "fatrop_ratio", "horizon_call_overhead_us", "ocp_peers"):
        assert key in data, key
    sec = data["ocp_peers"]
    cp = sec["call_path"]["6"]
    assert _pos(cp["kernel"]) and _pos(cp["thin"]) and cp["same_as_solve_horizon"]
    assert math.isclose(data["horizon_call_overhead_us"], 1e6 * cp["direct"], rel_tol=1e-9)
    assert 0 < cp["direct"] < cp["thin"]
    assert sec["acados"]["skipped"] is True and data["acados_ratio"] == {"6": None, "10": None}
    for k in ocp_peers.TARGETS:
        assert k in data["targets"] and k in data["verdicts"]
    assert "targets (issue 26)" in stdout and "acados" in stdout
    d = sec["closed_loop"]["fpirhc_direct"]
    assert d["rule"] == "shooting" and d["status"] == "ok"
    if sec["fatrop"]["skipped"]:
        assert all(v is None for v in data["fatrop_ratio"].values())
        return
    assert set(data["fatrop_ratio"]) == {"6", "10"}
    for N, r in data["fatrop_ratio"].items():
        e = sec["fatrop"]["per_N"][N]
        assert _pos(e["time"]) and _pos(e["fpirhc_matched_time"]) and e["matched"]
        assert math.isclose(r, e["time"] / e["fpirhc_matched_time"], rel_tol=1e-9)
        assert e["same_minimum"] + e["distinct_minima"] == len(e["problems"])
        for p in e["problems"]:
            assert p["grad"] < 1e-3 * data["horizon"][N]["grad_before"]  # FATROP's forces: nearly stationary for Psi
            if p["same_minimum"]:
                assert p["force_difference"] < 1e-4
    fl = sec["fatrop"]["closed_loop"]
    assert _pos(fl["wall"]) and fl["horizons"] == round(fl["T"] / 1e-3) // 4


def test_quick_run_dof_section(quick):
    """Issue 25: per-horizon solves against D for chains of order 2 and 3, IPOPT at matched |grad Psi|."""
    from fpirhc.bench import dof

    data, stdout = quick
    sec = data["dof"]
    assert sorted(sec["times"]) == ["order2_N6", "order3_N6"]
    for key, rows in sec["times"].items():
        n = int(key[5])
        assert sorted(rows, key=int) == [str(D) for D in dof.QUICK["dofs"]]
        for D, r in rows.items():
            assert r["nx"] == (6 - n) * 3 * int(D)
            assert _pos(r["shooting"]["time"]) and _pos(r["transpose"]["time"])
            assert r["shooting"]["grad_after"] < 1e-3 * r["shooting"]["grad_before"]  # converged (round-off floor)
    for g in sec["growth"].values():
        assert g["endpoints_2_16"] is None and g["fit"] is not None  # quick: D up to 4 only
    for k in dof.TARGETS:
        assert k in data["targets"] and k in data["verdicts"]
    assert "per-horizon solve against D" in stdout
    if not _ipopt.available():
        assert data["ipopt_ratio_dof"] == {} and sec["ipopt"]["skipped"] is True
        return
    assert set(data["ipopt_ratio_dof"]) == {"N6"} and set(data["ipopt_ratio_dof"]["N6"]) == {"2"}
    m = sec["ipopt"]["N6"]["2"]
    assert math.isclose(data["ipopt_ratio_dof"]["N6"]["2"], m["ipopt_time"] / m["shooting_time"], rel_tol=1e-9)
    for p in m["problems"]:
        assert p["matched"] == (p["shooting_grad"] <= max(p["ipopt_grad"], 1e-12))
        # which minimum: the chain of 2 at N = 6 has one, which shooting (either rule) and IPOPT all reach
        for who in ("shooting", "shift"):
            assert math.isclose(p[f"{who}_cost_gap"], (p[f"{who}_cost"] - p["ipopt_cost"]) / max(1, abs(p["ipopt_cost"])))
            assert p[f"{who}_same_minimum"] and abs(p[f"{who}_cost_gap"]) <= dof.SAME_MINIMUM
    assert m["same_minimum"] and m["ratio_same_minimum"] is not None and _pos(m["ratio_same_minimum"])
    assert "which minimum" in stdout


def test_which_minimum_is_told_by_the_cost_gap():
    """The bench's same-minimum flag and the ratio over the problems at IPOPT's minimum (issue 25d's horizon 3 at
    N = 40: convex, shift and IPOPT end in three strict minima)."""
    from fpirhc.bench import dof

    assert dof.cost_gap(2.0, 1.0) == 1.0 and dof.cost_gap(0.5 + 1e-9, 0.5) == pytest.approx(1e-9)
    assert dof.cost_gap(float("nan"), 1.0) is None and dof.cost_gap(1.0, float("inf")) is None
    rows = [dict(ipopt_time=4.0, shooting_time=1.0, shooting_same_minimum=True),
            dict(ipopt_time=9.0, shooting_time=0.5, shooting_same_minimum=False)]
    assert dof._ratio_where(rows, "shooting") == 4.0  # the second problem ended elsewhere: left out
    assert dof._ratio_where(rows[1:], "shooting") is None


def test_quick_run_runner_section(quick):
    """Issue 22's runner figures, made by whole sweeps (at --quick's sizes: no verdict on them)."""
    from fpirhc.bench import runner_bench as rb

    data, _ = quick
    r, p = data["runner"], rb.QUICK
    assert r["short"]["jobs"] == p["n_short"] and r["study"]["jobs"] == p["n_10k"]  # every job stored
    for x in (r["short"], r["study"]):
        assert 0 < x["startup"] < x["wall"] and _pos(x["loop_seconds"]) and 0 < x["efficiency"] <= 1.05
        assert math.isclose(x["ideal"], x["loop_seconds"] / 2 + x["startup"], rel_tol=1e-12)
        assert x["in_worker_overhead_ms_median"] > 0 and _pos(x["store_bytes"])
    assert 0 < r["study"]["cached_rerun_seconds"] < r["study"]["wall"]
    b = r["bytes_per_run"]
    assert b["full"] > b["full_every_10"] > b["summary"] > 0 and b["full"] > b["horizons"] > b["summary"]
    assert r["synthetic"]["runs"] == r["synthetic"]["n_read"] == p["synthetic"] and r["synthetic"]["n_steps_runs"] == 100
    keys = data["runner_keys"]
    assert keys["sweep_overhead_ms_per_run"] == r["short"]["overhead_ms_per_run"]
    assert keys["first_job_100k_seconds"] is None and keys["new_job_into_100k_seconds"] is None  # no 100,000 in quick
    v = rb.verdicts(data)
    assert set(v) == set(rb.TARGETS) and all(x is None for x in v.values())  # quick's sizes are not the targets'
    full = dict(data, runner=dict(r, settings=rb.FULL))
    assert rb.verdicts(full)["sweep_overhead_ms_per_run"] == (keys["sweep_overhead_ms_per_run"] <= 5.0)
    for x in (r["short"], r["study"]):  # the breakdown of the overhead: two workers' core time, every part found
        w = x["where_ms_per_run"]
        assert math.isclose(w["total"], x["overhead_ms_per_run"], rel_tol=1e-9)
        assert w["in_job"] > 0 and w["between_jobs"] > 0 and w["worker_idle"] >= 0 and w["driver_cpu"] > 0
        assert abs(w["residual"]) < 0.05 * w["total"]  # two workers' whole time is accounted for


def test_the_host_speed_probe_times_compiled_loops_only(monkeypatch):
    """With the kernels off there is no compiled loop to time: the probe says None rather than timing Python."""
    import fpirhc.method._compile as C
    from fpirhc.bench.common import reference_loop_ms

    monkeypatch.setattr(C, "ENABLED", False)
    assert reference_loop_ms() is None


def test_the_runner_breakdown_adds_each_workers_time_as_it_went():
    """Two workers, hand-made: worker 1 runs jobs [0, 1] s (loop 0.6) and [1.5, 2] (loop 0.3); worker 2 starts
    at 0.5 and runs [0.5, 2.5] (loop 1.5); the sweep's first job starts 1 s after the command and it ends at 3 s
    after its first job. In the job: 0.4 + 0.2 + 0.5; between: 0.5; idle: worker 1 1 s after its last, worker 2
    0.5 before its first and 0.5 after its last. Per run (3 runs), in ms."""
    import pandas as pd

    from fpirhc.bench.runner_bench import _where

    t = pd.Timestamp("2026-12-25 12:00:00", tz="UTC")
    sec = lambda x: t + pd.Timedelta(seconds=x)  # noqa: E731
    runs = pd.DataFrame({"pid": [1, 1, 2], "started": [sec(0), sec(1.5), sec(0.5)],
                         "finished": [sec(1), sec(2), sec(2.5)], "loop_seconds": [0.6, 0.3, 1.5]})
    w = _where(runs, wall=4.0, t0=t.timestamp() - 1.0, driver_cpu=0.3)
    assert math.isclose(w["in_job"], 1100 / 3) and math.isclose(w["between_jobs"], 500 / 3)
    assert math.isclose(w["worker_idle"], 2000 / 3) and math.isclose(w["driver_cpu"], 100)
    assert math.isclose(w["total"], (2 * 3.0 - 2.4) / 3 * 1e3) and abs(w["residual"]) < 1e-9


@pytest.mark.slow
def test_quick_run_without_casadi_reports_ipopt_skipped(tmp_path):
    """With casadi unimportable (a shim module that raises ImportError) the harness still runs."""
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "casadi.py").write_text("raise ImportError('casadi hidden by the test')\n")
    path = tmp_path / "nocasadi.json"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(shim)] + os.environ.get("PYTHONPATH", "").split(os.pathsep)))
    # the sections that reach casadi (IPOPT in horizon) and the real-time factor; the others cost 66 of its 70 s
    out = subprocess.run([sys.executable, "-m", "fpirhc.bench", "--quick", "--horizons", "6", "--no-sweep",
                          "--only", "horizon,closed_loop", "--json", str(path)], capture_output=True, text=True,
                         timeout=1200, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    data = json.loads(path.read_text())
    assert data["machine"]["casadi"] is None
    assert data["ipopt"]["skipped"] is True and "casadi not installed" in data["ipopt"]["reason"]
    assert data["ipopt_ratio"] == {"6": None}
    assert data["verdicts"]["ipopt_ratio_N6"] is None
    assert _pos(data["real_time_factor"]) and _pos(data["horizon"]["6"]["rules"]["lm"]["time"])
    assert data["sweep"]["skipped"] is True
    assert "skipped: casadi not installed" in out.stdout


def _problem(N=6):
    problems, _ = bench.capture_problems(N, 2, 0.05)
    return problems[-1]


def test_capture_problems_match_the_recorded_run():
    problems, meta = bench.capture_problems(6, 3, 0.05)
    assert len(problems) == len(meta) >= 2
    assert all(isinstance(p, HorizonProblem) and p.N == 6 for p in problems)
    assert all(m["reconstruction_error"] < 1e-9 for m in meta)
    assert len({m["horizon"] for m in meta}) == len(meta)


def test_text_and_markdown_render_a_skipped_ipopt():
    """The tables render from a minimal result with IPOPT and the sweep skipped (casadi-free path)."""
    h = dict(nx=24, grad_before=1.0, grad_time=1e-4, jacobian_full_time=2e-4, jacobian_coloured_time=1e-4,
             jacobian_coloured_evals=12, rules={r: dict(time=1e-3, grad_after=0.1) for r in ("transpose", "newton", "lm")})
    out = dict(quick=True, machine=bench.machine_info(), horizon={"6": h}, ipopt=dict(skipped=True, reason="casadi not installed"),
               growth=dict(N_from=6, N_to=6, exponents={"grad_time": None}),
               closed_loop=dict(horizon=6, rule="transpose", iterations=21, n_steps=100, T=0.1, wall=0.2,
                                steps_per_second=500.0, real_time_factor=0.5, extrapolated_wall_6s=12.0),
               sweep=dict(skipped=True, reason="disabled"), targets=bench.TARGETS, total_time=1.0,
               ipopt_ratio={"6": None}, real_time_factor=0.5, sweep_speedup=None)
    out["verdicts"] = bench._verdicts(out)
    assert out["verdicts"]["real_time_factor"] is False and out["verdicts"]["ipopt_ratio_N6"] is None
    md = bench.to_markdown(out)
    assert "skipped: casadi not installed" in md and md.count("\n|---") >= 3
    assert "skipped" in bench.to_text(out)


def test_update_markdown_replaces_only_between_markers(tmp_path):
    p = tmp_path / "B.md"
    p.write_text(f"head\n{bench.BEGIN}\nold\n{bench.END}\ntail\n")
    out = json.loads(json.dumps(dict(quick=True, machine=bench.machine_info(), horizon={}, ipopt=dict(skipped=True, reason="x"),
                                     growth=dict(N_from=6, N_to=6, exponents={}),
                                     closed_loop=dict(horizon=6, rule="t", iterations=21, n_steps=1, T=0.1, wall=1.0,
                                                      steps_per_second=1.0, real_time_factor=0.1,
                                                      extrapolated_wall_6s=60.0),
                                     sweep=dict(skipped=True, reason="x"), targets=bench.TARGETS,
                                     verdicts={}, total_time=0.0)))
    bench.update_markdown_file(p, out)
    text = p.read_text()
    assert text.startswith("head\n") and text.endswith("tail\n") and "old" not in text
    assert "closed loop (fig9 preset)" in text


casadi_only = pytest.mark.skipif(not _ipopt.available(), reason="casadi not installed (the [bench] extra)")


@casadi_only
def test_casadi_nlp_is_the_horizon_problem():
    """Residuals and cost of the CasADi NLP equal HorizonProblem's at the initial guess and a random point."""
    hp = _problem()
    ip = _ipopt.IpoptHorizon(hp.plant, hp.costs, hp.N, hp.dt)
    p = ip.parameters(hp)
    rng = np.random.default_rng(0)
    x0 = hp.initial_guess()
    for x in (x0, x0 + rng.normal(scale=1e-3, size=x0.size)):
        w = x[:ip.n_var]
        np.testing.assert_allclose(np.asarray(ip.residual_fn(w, p)).ravel(), hp.residuals(x).ravel(),
                                   rtol=1e-10, atol=1e-6)
        assert math.isclose(float(ip.cost_fn(w, p)), float(hp.cost(x)), rel_tol=1e-10, abs_tol=1e-12)


@casadi_only
def test_ipopt_solution_zeroes_grad_psi_with_plus_sign():
    hp = _problem()
    ip = _ipopt.IpoptHorizon(hp.plant, hp.costs, hp.N, hp.dt)
    sol = ip.solve(hp)
    assert sol["success"], sol["status"]
    g = ip.grad_at_solution(hp, sol)
    g0 = float(np.linalg.norm(hp.grad(hp.initial_guess())))
    assert g["sign"] == 1 and g["grad"] < 1e-6 * g0 < g["grad_minus"]
    assert np.linalg.norm(hp.residuals(g["x"])) < 1e-6
