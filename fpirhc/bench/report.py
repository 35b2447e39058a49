"""The benchmark's verdicts and tables: text, Markdown, and the generated block of BENCHMARKS.md."""
from __future__ import annotations


from . import ocp_peers, peer

from . import dof as dof_bench
from . import runner_bench, store_bench, sweep_bench
from .common import PAPER_ITERATIONS, SECTIONS, SHOOTING_TOL, STEP_RULES

def _verdicts(out) -> dict:
    v = {}
    rtf = out.get("real_time_factor")
    v["real_time_factor"] = None if rtf is None else bool(rtf >= 10.0)
    r = out.get("ipopt_ratio", {})
    v["ipopt_ratio_N6"] = None if r.get("6") is None else bool(r["6"] >= 10.0 and out["ipopt"]["6"]["matched"])
    v["ipopt_ratio_N40"] = None if r.get("40") is None else bool(r["40"] > 1.0 and out["ipopt"]["40"]["matched"])
    ex = out["growth"]["exponents"]
    if out["growth"]["N_to"] == out["growth"]["N_from"]:
        v["growth"] = None
    else:
        keys = ("grad_time", "jacobian_coloured_time")
        v["growth"] = all(ex[k] is not None and ex[k] <= 2.0 for k in keys)
    s = out.get("sweep_speedup")
    v["sweep_speedup"] = None if s is None else bool(s >= 1.7)
    v.update(sweep_bench.verdicts(out))
    v.update(store_bench.verdicts(out.get("store_read_seconds") or {}))
    if "runner" in out:
        v.update(runner_bench.verdicts(out))
    if "peer" in out:
        v.update(peer.verdicts(out))
    if "ocp_peers" in out:
        v.update(ocp_peers.verdicts(out))
    v.update(dof_bench.verdicts(out))
    return v


# ---------------------------------------------------------------------------------------------------------
# output
# ---------------------------------------------------------------------------------------------------------
def _f(v, unit="", scale=1.0, fmt="{:.3g}"):
    if v is None:
        return "-"
    return fmt.format(v * scale) + unit


def _rows(out):
    """Tables as (title, header, rows)."""
    tables = []
    Ns = list(out["horizon"])
    # the rules every N has (a JSON from an older fpirhc may lack 'shooting')
    rules = [r for r in STEP_RULES if all(r in out["horizon"][N]["rules"] for N in Ns)]
    hdr = ["N", "nx", "|grad| start", "grad eval", "J full", "J coloured (evals)"] + \
          [_rule_label(r) for r in rules] + [f"{r} |grad|" for r in rules]
    rows = []
    for N in Ns:
        h = out["horizon"][N]
        rows.append([N, h["nx"], _f(h["grad_before"]), _f(h["grad_time"], " us", 1e6),
                     _f(h["jacobian_full_time"], " us", 1e6),
                     _f(h["jacobian_coloured_time"], " us", 1e6) + f" ({h['jacobian_coloured_evals']})"]
                    + [_f(h["rules"][r]["time"], " ms", 1e3) for r in rules]
                    + [_f(h["rules"][r]["grad_after"]) for r in rules])
    if rows:
        tables.append(("fpirhc per horizon (medians; FPI rules at the paper's settings: 21 steps, J every 10; "
                       "shooting to its tol)", hdr, rows))
    ip = out["ipopt"]
    if ip.get("skipped") and "horizon" not in out.get("sections", SECTIONS):
        pass  # not measured in this run (--only)
    elif ip.get("skipped"):
        tables.append(("CasADi/IPOPT", ["status"], [[f"skipped: {ip.get('reason')}"]]))
    else:
        hdr = ["N", "build", "IPOPT solve", "IPOPT iters", "|grad| at IPOPT", "fpirhc matched", "rule x steps",
               "fpirhc |grad|", "matched", "ipopt_ratio", "best FPI rule |grad|", "IPOPT to lm-21 level",
               "lm 21 steps", "ratio at lm-21"]
        rows = []
        for N in Ns:
            r = ip[N]
            rs = sorted({f"{a}x{b}" for a, b in zip(r["fpirhc_matched_rules"], r["fpirhc_matched_iterations"]) if a})
            rows.append([N, _f(r["build_time"], " ms", 1e3), _f(r["time"], " ms", 1e3), _f(r["iterations"]),
                         _f(r["grad"]), _f(r["fpirhc_matched_time"], " ms", 1e3), ",".join(rs) or "-",
                         _f(r["fpirhc_matched_grad"]), "yes" if r["matched"] else "no", _f(r["ratio"]),
                         _f(r.get("fpi_best_grad")) + (" (matched)" if r.get("fpi_matched") else ""),
                         _f(r["ipopt_time_to_lm21_level"], " ms", 1e3), _f(r["lm21_time"], " ms", 1e3),
                         _f(r["ratio_at_lm21_level"])])
        tables.append(("CasADi/IPOPT on the same problems (medians)", hdr, rows))
    ex = out["growth"]["exponents"]
    if ex:
        tables.append((f"growth exponent p (t ~ N^p), N = {out['growth']['N_from']} -> {out['growth']['N_to']}",
                       list(ex), [[_f(ex[k], fmt="{:.2f}") for k in ex]]))
    cl = out["closed_loop"]
    if cl:
        tables.append(("closed loop (fig9 preset)", ["N", "rule", "steps", "T [s]", "wall [s]", "steps/s",
                                                     "real-time factor", "6 s extrapolated"],
                       [[cl["horizon"], f"{cl['rule']} x {cl['iterations']}", cl["n_steps"], _f(cl["T"]),
                         _f(cl["wall"]), _f(cl["steps_per_second"], fmt="{:.0f}"), _f(cl["real_time_factor"]),
                         _f(cl["extrapolated_wall_6s"], " s")]]))
    sw = out["sweep"]
    if sw.get("skipped"):
        tables.append(("sweep", ["status"], [[f"skipped: {sw.get('reason')}"]]))
    else:
        rows = []
        for s in (sw, out.get("sweep_paper_length"), out.get("sweep_joblib")):
            if s:
                rows.append([s["method"], s["jobs"], _f(s["T"], " s") + f" ({_f(s.get('job_seconds'), ' s')})",
                             _f(s["wall_1"], " s"), _f(s["wall_2"], " s"),
                             _f(s["speedup"], fmt="{:.2f}x"), _f(s.get("wall_2_warm"), " s"),
                             _f(s.get("speedup_warm"), fmt="{:.2f}x"),
                             f"{_f(s.get('cpu_per_wall_1'), fmt='{:.2f}')} / {_f(s.get('cpu_per_wall_2'), fmt='{:.2f}')}",
                             f"{_f(s.get('fixed_1'), ' s')} / {_f(s.get('fixed_2'), ' s')}"])
        tables.append((f"sweep scaling (fig9 jobs, {sw['param']} varied; first row is the measured target)",
                       ["via", "jobs", "T per job (compute s)", "wall n_jobs=1", "wall n_jobs=2", "speed-up",
                        "n_jobs=2, workers warm", "speed-up warm", "CPU s per wall s (1 / 2 jobs)",
                        "fixed cost: cached rerun (1 / 2 jobs)"], rows))
    tables += sweep_bench.rows(out) + store_bench.rows(out) + runner_bench.rows(out) + peer.tables(out) + \
        ocp_peers.tables(out) + dof_bench.tables(out)
    vr = out["verdicts"]
    tables.append(("targets (issues 5, 11 and 12)", ["target", "met"],
                   [[out["targets"][k], {True: "yes", False: "NO", None: "n/a"}[vr.get(k)]] for k in out["targets"]]))
    return tables


def _rule_label(rule):
    return f"shooting to {SHOOTING_TOL:g}" if rule == "shooting" else f"{rule} {PAPER_ITERATIONS} steps"


def _machine_line(out):
    m = out["machine"]
    return (f"machine: {m['cpu_model']}, cpu_count={m['cpu_count']}, affinity={m['affinity_cores']}; "
            f"Python {m['python']}, numpy {m['numpy']}, casadi {m['casadi'] or 'absent'}, fpirhc {m['fpirhc']} "
            f"({m['git_commit'] or 'no git'}); {m['date_utc']}"
            + (f"; load average {m['load_average'][0]:.2f} at start" if m.get("load_average") else "")
            + (f", {m['load_average_end'][0]:.2f} at end" if m.get("load_average_end") else "")
            + (f"; host speed (a fig9 T = 0.3 s loop) {m['reference_loop_ms']:.2f} ms at start"
               if m.get("reference_loop_ms") else "")
            + (f", {m['reference_loop_ms_end']:.2f} ms at end" if m.get("reference_loop_ms_end") else "")
            + ("; QUICK configuration" if out["quick"] else ""))


def to_markdown(out) -> str:
    lines = [_machine_line(out), ""]
    for title, hdr, rows in _rows(out):
        def cell(v):
            return str(v).replace("|", "\\|")
        lines += [f"**{title}**", "", "| " + " | ".join(map(cell, hdr)) + " |", "|" + "---|" * len(hdr)]
        lines += ["| " + " | ".join(map(cell, r)) + " |" for r in rows]
        lines.append("")
    if out["sweep"].get("note"):
        lines.append(f"Sweep note: {out['sweep']['note']}")
        lines.append("")
    if out.get("code", {}).get("changed_during_run"):
        lines += ["**WARNING: fpirhc sources changed during the run; numbers mix code versions.**", ""]
    return "\n".join(lines)


def to_text(out) -> str:
    lines = [_machine_line(out), ""]
    for title, hdr, rows in _rows(out):
        cells = [list(map(str, hdr))] + [list(map(str, r)) for r in rows]
        w = [max(len(c[i]) for c in cells) for i in range(len(hdr))]
        lines.append(title)
        for k, c in enumerate(cells):
            lines.append("  " + "  ".join(s.rjust(w[i]) for i, s in enumerate(c)))
            if k == 0:
                lines.append("  " + "  ".join("-" * x for x in w))
        lines.append("")
    if out["sweep"].get("note"):
        lines.append(f"sweep note: {out['sweep']['note']}")
    if out.get("code", {}).get("changed_during_run"):
        lines.append("WARNING: fpirhc sources changed during the run; numbers mix code versions")
    lines.append(f"total benchmark time {out['total_time']:.1f} s")
    return "\n".join(lines)


BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"


def markers(block: str = "main") -> tuple[str, str]:
    """The comment lines delimiting a generated block of BENCHMARKS.md (``main`` is the plain one)."""
    if block == "main":
        return BEGIN, END
    return f"<!-- bench:{block}:begin -->", f"<!-- bench:{block}:end -->"


def update_markdown_file(path, out, block: str = "main") -> None:
    """Replace the text between the bench markers of ``path`` (block ``block``) with the tables of ``out``."""
    BEGIN, END = markers(block)
    with open(path) as f:
        text = f.read()
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{path}: markers {BEGIN} ... {END} not found")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    with open(path, "w") as f:
        f.write(head + BEGIN + "\n" + to_markdown(out) + "\n" + END + tail)
