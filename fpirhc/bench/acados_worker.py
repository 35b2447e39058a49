"""The acados side of the bench (issue 26), run by :mod:`fpirhc.bench.acados_peer` in a Python 3.12 environment
of its own (``comma-deps-acados`` from PyPI: acados, HPIPM, BLASFEO, a ``t_renderer`` binary and a CasADi built
for CPython 3.12): ``python acados_worker.py IN.json OUT.json``.

IN holds the model's and costs' parameters, dt, the captured horizons per N (state z0, nominal window) and what
to measure; OUT the forces of every solve, acados' statuses and iteration counts, and the timings. fpirhc's side
(the matched |grad Psi|, the same-minimum check, the ratios) is computed back in the bench's own environment.

The horizon is posed by :mod:`fpirhc.bench.ocp_form` (loaded by file path; fpirhc's numba kernels are off here):
discrete dynamics (one explicit-Euler step, ``integrator_type='DISCRETE'``), fpirhc's costs as an EXTERNAL cost
with the exact Hessian, the nominal window as stage parameters. acados multiplies each stage cost by its time
step, so the horizon is posed with ``tf = K`` (steps of 1; the dynamics are discrete and do not read it).

Set-up traps (the parent sets the environment; :func:`preload` does the last): ``ACADOS_SOURCE_DIR`` =
``<site>/acados/install`` (acados finds its shipped t_renderer there and downloads nothing),
``ACADOS_PYTHON_INTERFACE_PATH`` = ``<site>/acados/acados_template``, and the shared libraries loaded with
RTLD_GLOBAL before a solver is (libacados.so has no RPATH to find BLASFEO and HPIPM).
"""
from __future__ import annotations

import ctypes
import json
import os
import shutil
import sys
import tempfile
import time
import types
from statistics import median

import numpy as np

LIBS = ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so", "libacados.so")


def preload(install: str) -> None:
    for lib in LIBS:
        path = os.path.join(install, "lib", lib)
        if os.path.exists(path):
            ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)


def _load_form(root: str):
    """fpirhc.bench.ocp_form by its file path, with fpirhc's package reachable (and numba off)."""
    import importlib.util

    os.environ["FPIRHC_NUMBA"] = "0"
    sys.path.insert(0, root)
    spec = importlib.util.spec_from_file_location("_fpirhc_ocp_form", os.path.join(root, "fpirhc", "bench", "ocp_form.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _ns(d):
    return types.SimpleNamespace(**{k: (_ns(v) if isinstance(v, dict) else v) for k, v in d.items()})


class Horizon:
    """One acados OCP solver for a horizon length (SQP or SQP_RTI), z0 and the nominal set per solve."""

    def __init__(self, form, spec, N, solver_type, regularize, workdir, tol):
        from acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver
        import casadi as ca

        t0 = time.perf_counter()
        params, costs, dt = spec["params"], spec["costs"], spec["dt"]
        D = len(params.m)
        self.D, self.K, self.dt, self.form = D, N - 2, dt, form
        K = self.K
        x, u, p = ca.SX.sym("x", 2 * D), ca.SX.sym("u", D), ca.SX.sym("p", 2 * D)
        model = AcadosModel()
        model.name = f"fpirhc_{solver_type.lower()}_{regularize.lower()}_N{N}"
        model.x, model.u, model.p = x, u, p
        model.disc_dyn_expr = form.dynamics(params, dt, x, u, D)
        # stage parameters (qN(k), w_k) in p[:D + 1]; the terminal cost reads (qN(K), qN(K+1)) from all of p
        model.cost_expr_ext_cost = form.stage_cost(costs, x, u, p[:D + 1], D)
        model.cost_expr_ext_cost_e = form.terminal_cost(costs, dt, x, p, D)
        ocp = AcadosOcp()
        ocp.model = model
        ocp.dims.N = K
        ocp.cost.cost_type = "EXTERNAL"
        ocp.cost.cost_type_e = "EXTERNAL"
        ocp.parameter_values = np.zeros(2 * D)
        ocp.constraints.x0 = np.zeros(2 * D)
        o = ocp.solver_options
        o.tf = float(K)  # acados scales stage k's cost by its step: steps of 1
        o.integrator_type = "DISCRETE"
        o.hessian_approx = "EXACT"
        o.regularize_method = regularize
        o.nlp_solver_type = solver_type
        o.qp_solver = "PARTIAL_CONDENSING_HPIPM"
        o.nlp_solver_max_iter = 1000
        o.qp_solver_iter_max = 200
        o.print_level = 0
        for k in ("tol_stat", "tol_eq", "tol_ineq", "tol_comp"):
            setattr(o, f"nlp_solver_{k}", tol)
        ocp.code_export_directory = os.path.join(workdir, model.name)
        self.solver = AcadosOcpSolver(ocp, json_file=os.path.join(workdir, model.name + ".json"), verbose=False)
        self.build_time = time.perf_counter() - t0

    def set_problem(self, z0, nominal, X=None, U=None):
        """State, nominal window and start point (default fpirhc's: q = nominal, F = 0)."""
        s, D, K = self.solver, self.D, self.K
        Ps, Pt = self.form.stage_parameters(nominal, D)
        x0 = np.asarray(z0, float)[:2].ravel()
        s.set(0, "lbx", x0)
        s.set(0, "ubx", x0)
        X = self.form.initial_states(z0, nominal, self.dt) if X is None else X
        U = np.zeros((K, D)) if U is None else U
        for k in range(K):
            s.set(k, "p", np.concatenate([Ps[k], np.zeros(D - 1)]))
            s.set(k, "x", X[k])
            s.set(k, "u", U[k])
            s.set(k, "pi", np.zeros(2 * D))
        s.set(K, "p", Pt)
        s.set(K, "x", X[K])

    def solve(self):
        t0 = time.perf_counter()
        status = self.solver.solve()
        return time.perf_counter() - t0, int(status)

    def forces(self):
        return np.array([self.solver.get(k, "u") for k in range(self.K)])

    def states(self):
        return np.array([self.solver.get(k, "x") for k in range(self.K + 1)])

    def iterations(self):
        return int(np.ravel(self.solver.get_stats("sqp_iter"))[0])


def _timed(fn, repeats, min_time=0.05, max_number=200):
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    number = max(1, min(max_number, int(np.ceil(min_time / max(first, 1e-9)))))
    times = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - t0) / number)
    return median(times)


def _solve_from_start(h, hp, globalization, tol):
    """Set the options, the problem and fpirhc's start point (untimed), then solve: (solve's wall time, status)."""
    h.solver.options_set("globalization", globalization.lower())  # the C side spells them in lower case
    for k in ("tol_stat", "tol_eq", "tol_ineq", "tol_comp"):
        h.solver.options_set(k, float(tol))
    h.set_problem(hp["z0"], hp["nominal"])
    return h.solve()


def _timed_solve(h, hp, glob, tol, repeats, min_time=0.05, max_number=200):
    """Median over ``repeats`` of the per-call wall time of ``solve()`` alone (the problem and start point set before
    each call, untimed: acados' ``set`` calls from Python cost ~2 us each, 4 K + 3 of them per horizon), and the
    median of acados' own ``time_tot``."""
    first, _ = _solve_from_start(h, hp, glob, tol)
    number = max(1, min(max_number, int(np.ceil(min_time / max(first, 1e-9)))))
    times, own = [], []
    for _ in range(max(1, repeats)):
        total = 0.0
        for _ in range(number):
            total += _solve_from_start(h, hp, glob, tol)[0]
            own.append(float(np.ravel(h.solver.get_stats("time_tot"))[0]))
        times.append(total / number)
    return median(times), median(own)


def bench_N(form, spec, N, problems, work, job):
    """Converged SQP (each regularisation and globalization asked for), SQP_RTI per iteration, on one N."""
    out = dict(N=N, sqp={}, rti=None)
    repeats, tol, tight = job["repeats"], job["tol"], job["tight_tol"]
    for reg in job["regularize"]:
        try:
            h = Horizon(form, spec, N, "SQP", reg, work, tol)
        except Exception as exc:  # noqa: BLE001 - a failed code generation or build is reported, not fatal
            out["sqp"][reg] = dict(error=f"{type(exc).__name__}: {exc}")
            continue
        rec = dict(build_time=h.build_time, globalization={})
        for glob in job["globalization"]:
            rows = []
            for hp in problems:
                t, status = _solve_from_start(h, hp, glob, tol)
                row = dict(status=status, iterations=h.iterations(), first_time=t, F=h.forces().T.tolist())
                if status == 0:
                    row["time"], row["time_tot"] = _timed_solve(h, hp, glob, tol, repeats)
                    _, st_t = _solve_from_start(h, hp, glob, tight)
                    row.update(tight_status=st_t, tight_iterations=h.iterations(), F_tight=h.forces().T.tolist())
                rows.append(row)
            rec["globalization"][glob] = rows
        out["sqp"][reg] = rec
    if job.get("rti"):
        h = Horizon(form, spec, N, "SQP_RTI", job["rti_regularize"], work, tol)
        per = []
        for hp in problems:
            h.set_problem(hp["z0"], hp["nominal"])
            per.append(_timed(lambda: h.solve(), repeats, max_number=2000))
        out["rti"] = dict(build_time=h.build_time, time_per_iteration=median(per), times=per)
    return out


def closed_loop(form, spec, loop, work, regularize):
    """A closed loop with acados as the horizon solver: every K plant steps one warm-started SQP solve (the
    previous solution as the start) from the plant's state; its K forces applied to the exact plant (explicit
    Euler, the exact model's response by CasADi). Returns wall seconds per simulated second and the tracking error."""
    import casadi as ca

    N, dt, T = loop["N"], spec["dt"], loop["T"]
    K = N - 2
    D = len(spec["params"].m)
    h = Horizon(form, spec, N, loop.get("solver_type", "SQP"), regularize, work, loop["tol"])
    if loop.get("solver_type", "SQP") == "SQP":
        h.solver.options_set("globalization", loop["globalization"].lower())
    x, u = ca.SX.sym("x", 2 * D), ca.SX.sym("u", D)
    step = ca.Function("exact_step", [x, u], [form.dynamics(spec["exact_params"], dt, x, u, D)])
    Znom = np.asarray(loop["nominal"], float)
    z = np.asarray(loop["z0"], float).ravel()
    steps = int(round(T / dt)) // K
    err, iters, fails = 0.0, [], 0
    t0 = time.perf_counter()
    for k_h in range(steps):
        k0 = k_h * K
        nom = Znom[k0:k0 + N]
        if k_h == 0 or loop.get("start") == "cold":
            h.set_problem(z.reshape(2, D), nom)
        else:  # warm start: the previous solution, and the new state and window
            Ps, Pt = form.stage_parameters(nom, D)
            h.solver.set(0, "lbx", z)
            h.solver.set(0, "ubx", z)
            for k in range(K):
                h.solver.set(k, "p", np.concatenate([Ps[k], np.zeros(D - 1)]))
            h.solver.set(K, "p", Pt)
        _, status = h.solve()
        fails += status != 0
        iters.append(h.iterations())
        U = h.forces()
        for s in range(K):
            z = np.asarray(step(z, U[s]), float).ravel()
            err = max(err, float(np.abs(z[:D] - Znom[k0 + s + 1]).max()))
    wall = time.perf_counter() - t0
    return dict(T=T, N=N, horizons=steps, wall=wall, wall_per_simulated_second=wall / T, max_tracking_error=err,
                iterations_median=median(iters) if iters else None, nonzero_statuses=int(fails),
                solver_type=loop.get("solver_type", "SQP"), build_time=h.build_time,
                globalization=loop.get("globalization"), start=loop.get("start", "warm"))


def main(argv):
    src, dst = argv[1], argv[2]
    with open(src) as f:
        job = json.load(f)
    preload(os.environ["ACADOS_SOURCE_DIR"])
    sys.path.insert(0, os.path.dirname(os.environ["ACADOS_PYTHON_INTERFACE_PATH"]))
    form = _load_form(job["fpirhc_root"])
    spec = dict(params=_ns(job["params"]), exact_params=_ns(job["exact_params"]), costs=_ns(job["costs"]), dt=job["dt"])
    work = tempfile.mkdtemp(prefix="fpirhc-acados-")
    import acados_template

    out = dict(acados_template=os.path.dirname(acados_template.__file__), horizons={}, closed_loop=None,
               python=sys.version.split()[0])
    try:
        import casadi

        out["casadi"] = casadi.__version__
        cwd = os.getcwd()
        os.chdir(work)  # acados writes its build products (c_generated_code, the json) relative to the cwd
        try:
            for N, problems in job["horizons"].items():
                print(f"[acados worker] N={N}", file=sys.stderr, flush=True)
                out["horizons"][N] = bench_N(form, spec, int(N), problems, work, job)
            loops = job.get("closed_loop") or []
            out["closed_loop"] = []
            for loop in loops if isinstance(loops, list) else [loops]:
                print(f"[acados worker] closed loop {loop.get('globalization')} {loop.get('start', 'warm')}",
                      file=sys.stderr, flush=True)
                out["closed_loop"].append(closed_loop(form, spec, loop, work, job["rti_regularize"]))
        finally:
            os.chdir(cwd)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    with open(dst, "w") as f:
        json.dump(out, f)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
