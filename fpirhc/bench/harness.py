"""Benchmark harness (issue 5): ``python -m fpirhc.bench [--json FILE] [--quick] [--markdown]``.

Measures, in one process and one run, medians over repeats:

1. horizon problems captured from a real fig9 closed loop for N = 6, 10, 20, 40 (the plant state and the
   nominal window of a few horizons, recreated as :class:`~fpirhc.method.horizon.HorizonProblem`; the recreated
   |grad Psi| at the initial guess is checked against the one the run recorded);
2. fpirhc's per-horizon solve time for each step rule at the paper's settings (21 steps, J every 10), the
   |grad Psi| reached, the time per gradient evaluation and per Jacobian (``full`` and ``coloured``), and the
   growth exponent of each from N = 6 to N = 40 (``t ~ N^p``);
3. CasADi + IPOPT solving the same NLP (:mod:`fpirhc.method._ipopt`), built once per N (build time reported
   separately), its solve time and fpirhc's |grad Psi| at IPOPT's solution;
4. ``ipopt_ratio`` per N: IPOPT time / fpirhc time at comparable |grad Psi| (``lm`` or ``newton`` run with
   more and more steps until its |grad Psi| <= IPOPT's, or the best it reaches, flagged ``matched: false``);
   also the reverse comparison: IPOPT stopped (``max_iter``) as soon as it reaches the |grad Psi| that fpirhc's
   ``lm`` reaches in the paper's 21 steps;
5. closed-loop throughput of the fig9 preset (plant steps per second, real-time factor);
6. sweep scaling: a 6-job fig9 sweep with n_jobs = 1 and 2 (through ``python -m fpirhc.sweep`` when it exists
   and works, else joblib over :func:`fpirhc.simulate`; the output says which);
7. the runner at study size (:mod:`fpirhc.bench.runner_bench`): per-run overhead over 1,000 short jobs, a
   10,000-job sweep's efficiency and cached rerun, a 100,000-job sweep (first job, driver memory, the store it
   makes), bytes per run at each recording level.

Without CasADi the IPOPT parts are reported as skipped (``"ipopt": {"skipped": true, ...}``).
Progress goes to stderr, the table to stdout, everything measured to ``--json``.
"""
from __future__ import annotations

import argparse

import json

import os

import sys

import time

from . import ocp_peers, peer
from ..method import _ipopt

from . import dof as dof_bench
from . import runner_bench, store_bench, sweep_bench
from .common import (FULL, MATCH_RULES, PAPER_ITERATIONS, PAPER_JACOBIAN_EVERY, PAPER_T, QUICK, SECTIONS,  # noqa: F401
                     SHOOTING_TOL, STEP_RULES, TARGETS, _clean, _exponent, _loadavg, _log, core_fingerprint,
                     machine_info, reference_loop_ms)
from .report import BEGIN, END, _verdicts, to_markdown, to_text, update_markdown_file  # noqa: F401
from .scaling import bench_sweep
from .solvers import (_IpoptCache, _solve, _solve_timed, bench_closed_loop, bench_fpirhc, bench_ipopt,
                      capture_problems)

__all__ = ["run", "main", "machine_info", "capture_problems", "to_markdown", "to_text"]
SECTIONS = SECTIONS + ("dof",)  # issue 25: per-horizon cost against D and the order (bench/dof.py)
TARGETS = {**TARGETS, **dof_bench.TARGETS}

def run(quick=False, horizons=None, repeats=None, problems=None, ipopt=True, sweep=True, sweep_cli=None,
        ipopt_tol=1e-8, closed_loop_T=None, sweep_job_seconds=None, only=None, peer_section=True,
        dompc=True, peers=ocp_peers.PEERS, create_acados_env=False) -> dict:
    """Run the benchmark (the sections in ``only``, default all of :data:`SECTIONS`); returns the JSON-ready dict."""
    p = dict(QUICK if quick else FULL)
    only = tuple(only or SECTIONS)
    if "horizon" not in only:
        p["horizons"] = ()
    if horizons:
        p["horizons"] = tuple(horizons)
    if repeats:
        p["repeats"] = repeats
    if problems:
        p["problems"] = problems
    if closed_loop_T:
        p["closed_loop_T"] = closed_loop_T
    if sweep_job_seconds:
        p["sweep_job_seconds"] = sweep_job_seconds
    t_start = time.perf_counter()
    fingerprint = core_fingerprint()
    out = dict(schema=1, quick=bool(quick), settings=dict(p, iterations=PAPER_ITERATIONS,
                                                         jacobian_every=PAPER_JACOBIAN_EVERY, ipopt_tol=ipopt_tol),
               machine=machine_info(), horizon={}, ipopt={}, targets=dict(TARGETS), sections=list(only))
    out["machine"]["reference_loop_ms"] = reference_loop_ms()
    have_ipopt = ipopt and _ipopt.available() and "horizon" in only
    if not have_ipopt:
        reason = "disabled (--no-ipopt)" if not ipopt else "not in --only" if "horizon" not in only else \
            "casadi not installed (pip install 'fpirhc[bench]')"
        out["ipopt"] = dict(skipped=True, reason=reason)
        _log(f"IPOPT comparison skipped: {reason}")
    captured = {}
    for N in p["horizons"]:
        _log(f"N={N}: capturing {p['problems']} horizon problems from a fig9 closed loop (T={p['capture_T']})")
        probs, meta = capture_problems(N, p["problems"], p["capture_T"])
        captured[N] = probs
        _log(f"N={N}: fpirhc grad / Jacobian / {', '.join(STEP_RULES)} at {PAPER_ITERATIONS} steps")
        fp = bench_fpirhc(N, probs, p["repeats"])
        fp["problems"] = meta
        out["horizon"][str(N)] = fp
        if have_ipopt:
            _log(f"N={N}: CasADi/IPOPT and the matched comparison")
            out["ipopt"][str(N)] = bench_ipopt(N, probs, fp, p["repeats"], p["match_ladder"], ipopt_tol,
                                               p["ipopt_max_scan"])
    Ns = [int(n) for n in out["horizon"]]
    lo, hi = (min(Ns), max(Ns)) if Ns else (None, None)
    growth = {}
    for key in () if not Ns else ("grad_time", "jacobian_full_time", "jacobian_coloured_time"):
        growth[key] = _exponent(out["horizon"][str(lo)][key], out["horizon"][str(hi)][key], lo, hi)
    for rule in STEP_RULES if Ns else ():
        growth[f"{rule}_solve_time"] = _exponent(out["horizon"][str(lo)]["rules"][rule]["time"],
                                                 out["horizon"][str(hi)]["rules"][rule]["time"], lo, hi)
    out["growth"] = dict(N_from=lo, N_to=hi, exponents=growth)
    if have_ipopt:
        out["ipopt"]["skipped"] = False
        out["ipopt"]["casadi"] = _ipopt.casadi_version()
        out["ipopt_ratio"] = {str(N): out["ipopt"][str(N)]["ratio"] for N in Ns}
        out["ipopt_ratio_at_lm21_level"] = {str(N): out["ipopt"][str(N)]["ratio_at_lm21_level"] for N in Ns}
    else:
        out["ipopt_ratio"] = {str(N): None for N in Ns}
        out["ipopt_ratio_at_lm21_level"] = {str(N): None for N in Ns}
    if "closed_loop" in only:
        _log(f"closed loop: fig9, N=6, T={p['closed_loop_T']}")
        cl = bench_closed_loop(p["closed_loop_T"], p["repeats"])
        out["closed_loop"] = cl
        out["real_time_factor"] = cl["real_time_factor"]
        out["steps_per_second"] = cl["steps_per_second"]
    else:
        out["closed_loop"], out["real_time_factor"], out["steps_per_second"] = None, None, None
    if peer_section and "peer" in only and not captured:
        _log("peer: skipped (it compares on the horizon section's captured problems: add 'horizon' to --only)")
    if peer_section and "peer" in only and captured:  # issue 11: N = 100, do-mpc, the shooting closed loop (bench/peer.py)
        peer.run(out, captured, quick, p["repeats"], lambda hp, rule, tol: _solve(hp, rule, PAPER_ITERATIONS, tol=tol),
                 _solve_timed, capture_problems, lambda hp: _IpoptCache(hp.plant, hp.costs, hp.dt, ipopt_tol),
                 have_ipopt, _log, dompc=dompc)
    if peers and "peer" in only and captured:  # issue 26: FATROP, acados, the call path (bench/ocp_peers.py)
        ocp_peers.run(out, captured, quick, p["repeats"], lambda hp, rule, tol: _solve(hp, rule, PAPER_ITERATIONS, tol=tol),
                      _log, peers=peers, create_env=create_acados_env)
    out["sweep_main_job_speedup"] = out["sweep_main_job_efficiency"] = out["cached_rerun_seconds"] = None
    if sweep and "sweep" in only:
        # --quick measures through joblib (Hydra start-up would dominate its tiny jobs) unless asked otherwise
        sw = bench_sweep(p["sweep_job_seconds"], 1 if quick else min(3, p["repeats"]),
                         prefer_cli=sweep_cli if sweep_cli is not None else not quick)
        out["sweep"] = sw
        out["sweep_speedup"] = sw["speedup"]
        if sw["method"] == "fpirhc.sweep":
            # the paper preset's own length (T = 6 s, well under a second per job): start-up dominates
            _log("sweep: paper-length jobs (T = 6 s)")
            out["sweep_paper_length"] = bench_sweep(None, 1, prefer_cli=True, T=PAPER_T)
            # the same jobs without the runner: parallel compute alone
            out["sweep_joblib"] = bench_sweep(None, min(3, p["repeats"]), prefer_cli="joblib", T=sw["T"])
            out["cached_rerun_seconds"] = sw.get("fixed_2")  # the 6 jobs again, all cached, default launcher
            m = sweep_bench.bench_main_job(min(3, p["repeats"]), log=_log)
            out["sweep_main_job"] = m
            out["sweep_main_job_speedup"], out["sweep_main_job_efficiency"] = m["speedup"], m["efficiency"]
    else:
        out["sweep"] = dict(skipped=True, reason="disabled (--no-sweep)" if not sweep else "not in --only")
        out["sweep_speedup"] = None
    out["store_read_seconds"] = None
    if "store" in only:
        out["store"] = store_bench.bench_store(p["store_sizes"], repeats=min(3, p["repeats"]), log=_log)
        out["store_read_seconds"] = out["store"]["seconds"]
    if "runner" in only:  # issue 22: the runner at study size
        out["runner"] = runner_bench.bench_runner(quick, log=_log)
        out["runner_keys"] = runner_bench.keys(out["runner"])
        out.update(out["runner_keys"])
    out["ipopt_ratio_dof"] = None
    if "dof" in only:
        out["dof"] = dof_bench.bench_dof(quick, log=_log)
        out["ipopt_ratio_dof"] = out["dof"]["ipopt_ratio_dof"]
    out["verdicts"] = _verdicts(out)
    out["total_time"] = time.perf_counter() - t_start
    end_fp = core_fingerprint()
    out["code"] = dict(fingerprint_start=fingerprint, fingerprint_end=end_fp, changed_during_run=end_fp != fingerprint)
    out["machine"]["load_average_end"] = _loadavg()
    out["machine"]["reference_loop_ms_end"] = reference_loop_ms()
    if end_fp != fingerprint:
        _log("WARNING: fpirhc sources changed during the run; the numbers mix code versions, run again")
    return _clean(out)



def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fpirhc.bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", metavar="FILE", help="write every measurement to FILE")
    ap.add_argument("--quick", action="store_true", help="tiny configuration (N 6 and 10, 1 repeat, small T)")
    ap.add_argument("--markdown", action="store_true", help="print Markdown tables (for BENCHMARKS.md)")
    ap.add_argument("--from-json", metavar="FILE", help="do not measure: render the tables of a previous --json")
    ap.add_argument("--update-md", metavar="FILE", help="replace the tables between the bench markers of FILE")
    ap.add_argument("--md-block", default="main", help="which generated block of --update-md FILE (default main)")
    ap.add_argument("--horizons", type=lambda s: [int(v) for v in s.split(",")], help="e.g. 6,10,20,40")
    ap.add_argument("--repeats", type=int)
    ap.add_argument("--problems", type=int, help="horizon problems per N")
    ap.add_argument("--closed-loop-T", type=float, help="simulated seconds of the closed-loop throughput run")
    ap.add_argument("--ipopt-tol", type=float, default=1e-8)
    ap.add_argument("--no-ipopt", action="store_true", help="skip the CasADi/IPOPT comparison")
    ap.add_argument("--no-sweep", action="store_true", help="skip the sweep scaling")
    ap.add_argument("--only", type=lambda v: [x for x in v.split(",") if x], metavar="SECTIONS",
                    help=f"run only these sections (comma list of {', '.join(SECTIONS)}), e.g. --only store,sweep")
    ap.add_argument("--no-peer", action="store_true", help="skip the issue-11 section (N = 100, do-mpc, shooting loop)")
    ap.add_argument("--no-dompc", action="store_true", help="skip do-mpc in the issue-11 section")
    ap.add_argument("--peers", type=lambda v: [x for x in v.split(",") if x and x != "none"], metavar="PEERS",
                    help="issue-26 OCP peers (comma list of fatrop, acados; 'none'): default both, acados only if its "
                         "Python 3.12 environment exists; naming acados here creates it (pip, PyPI)")
    ap.add_argument("--sweep-job-seconds", type=float,
                    help="wall seconds one sweep job should take (T is calibrated to it; default 1.5, quick 0.2); "
                         "the runner's fixed start-up cost weighs less on longer jobs")
    ap.add_argument("--sweep-joblib", action="store_const", const=False, dest="sweep_cli",
                    help="measure the sweep with joblib even if fpirhc.sweep exists")
    ap.add_argument("--sweep-cli", action="store_const", const=True, dest="sweep_cli",
                    help="measure the sweep through python -m fpirhc.sweep (default except with --quick)")
    ap.add_argument("--blas-threads", type=int, metavar="N",
                    help="re-run with OPENBLAS/OMP/MKL_NUM_THREADS=N (BLAS threads must be set before numpy loads)")
    a = ap.parse_args(argv)
    bad = sorted(set(a.only or ()) - set(SECTIONS))
    bad_peers = sorted(set(a.peers or ()) - set(ocp_peers.PEERS))
    if bad_peers:
        ap.error(f"--peers: unknown peer(s) {', '.join(bad_peers)}; allowed: {', '.join(ocp_peers.PEERS)}, none")
    if bad:
        ap.error(f"--only: unknown section(s) {', '.join(bad)}; allowed: {', '.join(SECTIONS)}")
    if a.blas_threads is not None:
        names = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
        if any(os.environ.get(k) != str(a.blas_threads) for k in names):
            env = dict(os.environ, **{k: str(a.blas_threads) for k in names})
            args = list(sys.argv[1:] if argv is None else argv)
            sys.stdout.flush()
            os.execve(sys.executable, [sys.executable, "-m", "fpirhc.bench"] + args, env)
    if a.from_json:
        with open(a.from_json) as f:
            out = json.load(f)
    else:
        out = run(quick=a.quick, horizons=a.horizons, repeats=a.repeats, problems=a.problems,
                  ipopt=not a.no_ipopt, sweep=not a.no_sweep, sweep_cli=a.sweep_cli,
                  ipopt_tol=a.ipopt_tol, closed_loop_T=a.closed_loop_T, sweep_job_seconds=a.sweep_job_seconds,
                  only=a.only, peer_section=not a.no_peer, dompc=not a.no_dompc,
                  peers=ocp_peers.PEERS if a.peers is None else tuple(a.peers),
                  create_acados_env=bool(a.peers and "acados" in a.peers))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1, allow_nan=False)
        _log(f"wrote {a.json}")
    if a.update_md:
        update_markdown_file(a.update_md, out, a.md_block)
        _log(f"updated {a.update_md}")
    print(to_markdown(out) if a.markdown else to_text(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
