"""The runs every claim needs, under one reading (issue 23): so that a reading has a verdict on every claim.

A reading's own runs (the five scenarios of :data:`fpirhc.results.readings.READING_SCENARIOS`) measure seven
of the claims. The others compare runs the readings sweep does not make: fig4 untamed (taming), fig9 with PID
from the start, fig4 and fig9 at N = 10 and 20 (the horizon claims) and the horizon-leverage cells
(:mod:`fpirhc.results.leverage`: the reading's iteration and the converged optimum over the horizon spans, and
adaptive tracking against applying F_opt from a start off the nominal). :func:`extra_sweeps` gives the sweep
CLI argument sets that make them under a reading's keys; :func:`extra_rows` finds them in a runs table, and
:func:`fpirhc.results.readings.claims_view` shows them to :func:`fpirhc.results.claims.evaluate_claims` as the
presets' runs, as it does the reading's own.

Where a reading cannot make a cell (a ConfigError: ``chain=optimized`` and ``tracking.target=predicted``
need horizon_dt = dt, ``tracking.mode=direct`` needs a target the forces apply to) the cell is left out and
:func:`extra_sweeps` says so; the claim that needs it is then judged on the cells that ran, or not measurable.
The converged optimum (``optimizer.rule=shooting``) takes the reading's other keys; with a velocity other than
forward it needs ``optimizer.hessian=fd`` (a column the claims' view drops with the other reading keys).
"""
from __future__ import annotations

import pandas as pd

from ..runs.config import ConfigError
from ..runs.scenarios import SCENARIOS, scenario_config
from .leverage import GRIDS, HORIZONS, LEVERAGE_T, STARTS
from .readings import READINGS_T, TARGET_OWN

__all__ = ["reading_overrides", "extra_sweeps", "extra_rows", "EXTRA_SCENARIOS"]

EXTRA_SCENARIOS = ("fig4", "fig4_untamed", "fig5", "fig9")
_TARGET = "tracking.target"
_SHOOT = "shooting"


def reading_overrides(values: dict, scenario: str) -> dict:
    """The overrides that put ``scenario`` under the reading ``values`` ({key: value} of READING_KEYS)."""
    out = {k: v for k, v in values.items() if k != _TARGET}
    t = values.get(_TARGET, TARGET_OWN)
    if t != TARGET_OWN and str(SCENARIOS[scenario].tracking.target) == "estimated":
        out[_TARGET] = t
    return out


def _fmt(v) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(f"{x:g}" for x in v) + "]"
    return f"{v:g}" if isinstance(v, float) else str(v)


def _ok(scenario: str, ov: dict) -> str:
    try:
        scenario_config(scenario, **ov)
        return ""
    except ConfigError as e:
        return str(e).splitlines()[0]


def _args(scenario_list, base: dict, axes: dict) -> tuple:
    return (f"scenario={','.join(scenario_list)}", *(f"{k}={_fmt(v)}" for k, v in base.items()),
            *(f"{k}={','.join(_fmt(x) for x in xs)}" for k, xs in axes.items()))


def extra_sweeps(values: dict, leverage: bool = True) -> tuple[list[tuple], list[str]]:
    """(sweep CLI argument sets that make every claim's runs under the reading ``values``, the cells left out
    with why). Each set is one ``python -m fpirhc.sweep`` call; its product holds only cells the reading can run.
    ``leverage`` False leaves out the leverage study's cells (96 runs of 3 s, most of the cost)."""
    calls, skipped = [], []
    # the claims' own extras at the readings' T: untamed fig4, fig4 and fig9 at N = 10, 20, fig9 PID from the
    # start, in one call where the overrides agree (a product: a few cheap runs more than needed)
    axes = {"+horizon": [6, 10, 20], "tracking.t_switch": [0.0, 1.0]}
    scen = ["fig4", "fig4_untamed", "fig9"]
    groups = {}
    for s in scen:
        groups.setdefault(tuple(sorted(reading_overrides(values, s).items())), []).append(s)
    for ov, ss in groups.items():
        calls.append(_args(ss, {**dict(ov), "T": READINGS_T}, axes))
    if not leverage:
        return calls, skipped
    # the leverage cells (T = 3 s): the reading's iteration and shooting on the nominal's start; shooting from
    # 0.5 m off with adaptive tracking and with F_opt applied
    on, off = STARTS["on the nominal"], STARTS["0.5 m off"]
    cells = [("fig9", values.get("optimizer.rule", "transpose"), "track", on), ("fig9", _SHOOT, "track", on)]
    cells += [(s, _SHOOT, m, off) for s in ("fig9", "fig5") for m in ("track", "direct")]
    for scen, rule, mode, start in cells:
        ov = {**reading_overrides(values, scen), "optimizer.rule": rule, "tracking.mode": mode, "q0_offset": list(start),
              "T": LEVERAGE_T}
        if rule == _SHOOT and values.get("constraint.velocity", "forward") != "forward":
            ov["optimizer.hessian"] = "fd"
        grids = []
        for h in GRIDS:
            why = _ok(scen, {**ov, "horizon": 6, "horizon_dt": h})
            if why:
                skipped.append(f"{scen} {rule} {mode} start {list(start)} horizon_dt={h:g}: {why}")
            else:
                grids.append(h)
        if grids:
            calls.append(_args([scen], ov, {"+horizon": list(HORIZONS), "horizon_dt": grids}))
    return calls, skipped


def _match(runs: pd.DataFrame, values: dict) -> pd.Series:
    """Rows of ``runs`` made under the reading ``values`` (rule: the reading's or shooting)."""
    m = runs["scenario"].astype(str).isin(EXTRA_SCENARIOS)
    for k, v in values.items():
        if k not in runs.columns:
            continue
        col = runs[k].astype(str)
        if k == _TARGET:
            own = runs["scenario"].astype(str).map(lambda s: str(SCENARIOS[s].tracking.target) if s in SCENARIOS else "")
            want = own.where((own != "estimated") | (v == TARGET_OWN), v)
            m &= col == want
        elif k == "optimizer.rule":
            m &= (col == str(v)) | (col == _SHOOT)
        else:
            m &= col == str(v)
    return m


def extra_rows(runs: pd.DataFrame, values: dict) -> pd.DataFrame:
    """The runs of ``runs`` made under the reading ``values`` (any scenario of :data:`EXTRA_SCENARIOS`, any T;
    ``optimizer.rule`` the reading's or shooting), for the claims beyond the reading's own runs;
    :func:`fpirhc.results.readings.claims_view` then shows them to the claims as the presets' runs."""
    if not len(runs):
        return runs
    return runs[_match(runs, values)]


def simulate_extras(values: dict) -> pd.DataFrame:
    """The claims' own extra runs of the reading ``values`` at the readings' T (fig4 untamed, fig4 and fig9 at
    N = 10 and 20, fig9 with PID from the start), simulated in this process (no store: a quick answer where the
    sweep CLI's per-call start-up costs more than the runs), as runs rows :func:`extra_rows` accepts."""
    from ..runs.provenance import run_id
    from ..runs.simulate import simulate_config
    from .load import runs_row

    rows = []
    cells = [(s, {"horizon": n}) for s in ("fig4", "fig4_untamed", "fig9") for n in (6, 10, 20)]
    cells.append(("fig9", {"tracking.t_switch": 0.0}))
    for scen, ov in cells:
        cfg = scenario_config(scen, **reading_overrides(values, scen), T=READINGS_T, **ov)
        rows.append(runs_row(simulate_config(cfg), run_id(cfg)))
    return pd.DataFrame(rows)
