"""readings.md, readings.csv and the readings figures (``python -m fpirhc.paper --readings``, issue 23).

:func:`write_readings` ranks every reading in the store, runs (through the caller's ``run``) the extra runs
every claim needs for the readings that lead the ranking and the default, ranks again with their verdicts on
every claim, and writes:

- ``readings.csv``: every reading, with its fidelity per scenario and per figure quantity (decades off the
  axis), its claims counts and key ranges; ``readings_effects.csv``, ``readings_interactions.csv``;
- ``readings.md``: the ranking's top, the default's rank, every claim for the top readings and the default, the
  main effects and the interactions that matter, the Pareto front, and the answer;
- ``readings.png`` (the top readings x the figure quantities), ``readings_effects.png``, ``readings_pareto.png``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..runs.config import flatten
from ..runs.scenarios import SCENARIOS
from .claims import CONTRADICTED, NOT_MEASURABLE, SUPPORTED
from .readings import (READING_KEYS, READING_SCENARIOS, READINGS_T, SPACE, SPACE_SIZE, TARGET_OWN, plot_readings, readings_matrix,
                       readings_table)
from .readings_extra import extra_rows, extra_sweeps, simulate_extras
from .readings_space import (interactions, main_effects, pareto_front, plot_effects, plot_pareto, reproduces,
                             two_way)
from .summary import format_markdown

__all__ = ["write_readings", "readings_markdown", "default_reading", "TOP", "READING_SWEEPS"]

TOP = 10
"""How many of the ranking's leaders get the extra runs (and a verdict on every claim), with the default."""

READING_SWEEPS = (("sweep=readings_full",), ("sweep=readings_full_target",))
"""The sweeps ``--readings`` runs: the full product of the open-choice keys, and its predicted-target half."""

_MARK = {SUPPORTED: "S", CONTRADICTED: "C", NOT_MEASURABLE: "-"}


def default_reading(keys=READING_KEYS) -> dict:
    """fpirhc's default reading: each key at the presets' value (``tracking.target`` the scenario's own)."""
    flat = flatten(SCENARIOS["fig9"])
    return {k: (TARGET_OWN if k == "tracking.target" else str(flat[k])) for k in keys}


def _values(row, keys) -> dict:
    return {k: str(row[k]) for k in keys}


def _chosen(table: pd.DataFrame, keys, top: int) -> list[dict]:
    chosen = [_values(r, keys) for _, r in table.head(top).iterrows()]
    d = {k: v for k, v in default_reading().items() if k in keys}
    if d not in chosen:
        chosen.append(d)
    return chosen


def write_readings(store, out, T=None, run=None, top: int = TOP, echo=print, leverage: bool = True,
                   in_process: bool = False) -> Path:
    """Rank the store's readings and write the files of the module docstring to ``out``. ``run(args_list)``
    runs sweep CLI argument sets into ``store`` (None: nothing is run, the stored extra runs are used);
    ``leverage`` False runs the claims' extras without the leverage study's cells; ``in_process`` simulates the
    claims' own extras (not the leverage cells) in this process instead, without storing them
    (:func:`fpirhc.results.readings_extra.simulate_extras`)."""
    from ..runs.store import Store

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    T = READINGS_T if T is None else T
    runs = Store(store).runs()
    table, claims = readings_table(runs, T)
    keys = [k for k in READING_KEYS if k in table.columns]
    if not len(table):
        (out / "readings.md").write_text(readings_markdown(table, {}, [], T=T))
        return out / "readings.md"
    chosen = _chosen(table, keys, top)
    skipped = []
    for values in chosen:
        calls, why = extra_sweeps(values, leverage)
        skipped += [f"{' '.join(f'{k.split(chr(46))[-1]}={v}' for k, v in values.items())}: {w}" for w in why]
        if run is not None:
            run(calls)
    if run is not None:
        runs = Store(store).runs()
    if in_process:
        sims = [simulate_extras(v) for v in chosen]
        runs = pd.concat([runs, *sims], ignore_index=True)
        skipped.append("all: the claims' own extras simulated in process (not stored); the leverage cells not run")
    wanted = {tuple(v[k] for k in keys) for v in chosen}

    def extra(values):
        return extra_rows(runs, values)

    again, claims_all = readings_table(runs, T, extra=extra, only=wanted)
    claims.update(claims_all)
    table = pd.concat([table[~table["reading"].isin(set(again["reading"]))], again], ignore_index=True)
    table = table.sort_values(["complete", "fidelity", "base_supported", "reading"],
                              ascending=[False, False, False, True], kind="stable").reset_index(drop=True)
    table.to_csv(out / "readings.csv", index=False, lineterminator="\n")
    space = table[table["complete"].astype(bool)]  # the effects and the front over readings with every run only
    eff = main_effects(space, keys)
    eff.to_csv(out / "readings_effects.csv", index=False, lineterminator="\n")
    inter = interactions(space, keys)
    inter.to_csv(out / "readings_interactions.csv", index=False, lineterminator="\n")
    front = pareto_front(space)
    if len(eff):
        plot_effects(eff, out / "readings_effects.png")
    plot_pareto(space, front, out / "readings_pareto.png")
    matrix = readings_matrix(runs, T)
    if len(matrix):
        plot_readings(matrix.reindex([r for r in table["reading"] if r in matrix.index]), out / "readings.png")
    labels = [table.loc[np.logical_and.reduce([table[k] == v[k] for k in keys]), "reading"] for v in chosen]
    labels = [s.iloc[0] for s in labels if len(s)]
    (out / "readings.md").write_text(readings_markdown(table, claims, labels, eff, inter, front, skipped, T))
    echo(f"wrote {out}/readings.md, .csv, _effects.csv, _interactions.csv and the figures ({len(table)} readings)")
    return out / "readings.md"


def readings_markdown(table, claims, chosen, effects=None, inter=None, front=None, skipped=(), T=READINGS_T,
                      top: int = TOP) -> str:
    """readings.md (see the module docstring)."""
    if not len(table):
        return "# Which reading reproduces the paper?\n\nNo runs of sweeps/readings_full.yaml in the store.\n"
    keys = [k for k in READING_KEYS if k in table.columns]
    n_base = int(table["base_measured"].max()) if table["base_measured"].notna().any() else 0
    full = table[table["complete"].astype(bool)]
    n_inc = len(table) - len(full)
    lines = ["# Which reading reproduces the paper?\n",
             f"{len(full)} readings with every scenario run (T = {T:g} s) of the {SPACE_SIZE:,} of the open-choice "
             "keys' product"
             + (f", and {n_inc} with some scenario not run (ranked after them, their fidelity over fewer scenarios; "
                "in readings.csv, left out of the effects, the front and the answer)" if n_inc else "") + " "
             f"(`sweeps/readings_full.yaml`, `sweeps/readings_full_target.yaml`: {', '.join(keys)}; each reading "
             f"runs {', '.join(READING_SCENARIOS)}), ranked by their fidelity to the paper's figure axes (the fraction "
             "of the quantities the figures show whose range is within half a decade of the axis, averaged over "
             f"the scenarios), then by the claims they support of the {n_base} their own runs measure "
             "(`base_supported`). `misses`: each quantity outside its axis with log10(run / axis), negative = too "
             "small. `delay_fig4`: fig4's mean signed delay of q behind qN [s] (negative = q leads).\n"]
    cols = ["reading", "fidelity"] + [f"fidelity_{s}" for s in READING_SCENARIOS
                                      if f"fidelity_{s}" in table and table[f"fidelity_{s}"].notna().any()] + [
        "base_supported", "claims_supported", "claims_measured", "misses", "max_abs_F_opt_fig9", "lambda_fig9",
        "rms_fig9", "delay_fig4"]
    shown = table[[c for c in cols if c in table.columns]].head(top).copy()
    shown.insert(0, "rank", np.arange(1, len(shown) + 1))
    lines += [f"## The top {top}\n", format_markdown(shown), ""]
    lines += _default_section(table, cols)
    lines += _claims_section(table, claims, chosen, skipped)
    if effects is not None and len(effects):
        e = effects[["key", "value", "n", "mean_fidelity", "max_fidelity", "mean_claims", "max_claims", "key_spread"]]
        lines += ["## Which key decides what: main effects\n",
                  "Over every complete reading with the value ("
                  + ("the whole product: balanced, each value meets every combination of the other keys"
                     if len(full) == SPACE_SIZE else "balanced only where the measured part is a full product of the "
                     "other keys; see \"The part of the space measured\"")
                  + f"): the mean and best fidelity, the mean and most claims supported (of {n_base}); "
                  "`key_spread` is the range of the key's mean fidelity over its values. Figure "
                  "`readings_effects.png`.\n", format_markdown(e), ""]
    if inter is not None and len(inter):
        lines += ["## The two-key interactions\n",
                  "`interaction`: the rms over the pair's cells of the mean fidelity the two main effects do not "
                  "explain (additive fit), `cell_spread` the range of the cells' means. The three largest, with "
                  "their tables of mean fidelity:\n", format_markdown(inter.head(8)), ""]
        for _, r in inter.head(3).iterrows():
            tw = two_way(table, r["key_a"], r["key_b"]).reset_index()
            lines += [f"### {r['key_a']} x {r['key_b']} (mean fidelity)\n", format_markdown(tw), ""]
    lines += _delay_section(table)
    if front is not None and len(front):
        fc = ["reading", "fidelity", "base_supported", "misses"]
        lines += ["## The Pareto front: fidelity against claims supported\n",
                  "The readings no other reading beats on both (figure `readings_pareto.png`):\n",
                  format_markdown(front[fc]), ""]
    lines += _space_section(full, keys)
    lines += _answer(full, {k: v for k, v in claims.items() if k in set(full["reading"])})
    return "\n".join(lines)


def _space_section(full, keys) -> list:
    """Which values of each key the measured readings cover."""
    rows = [{"key": k, "values measured": ", ".join(sorted(map(str, full[k].unique()))),
             "of": ", ".join(SPACE[k]) if k in SPACE else "-"} for k in keys]
    return ["## The part of the space measured\n", format_markdown(pd.DataFrame(rows)), ""]


def _default_section(table, cols) -> list:
    d = default_reading()
    m = np.logical_and.reduce([table[k] == v for k, v in d.items() if k in table.columns])
    if not m.any():
        return []
    rank = int(np.flatnonzero(m)[0]) + 1
    return [f"## The default reading: rank {rank} of {len(table)}\n",
            format_markdown(table.loc[m, [c for c in cols if c in table.columns]]), ""]


def _claims_section(table, claims, chosen, skipped) -> list:
    chosen = [c for c in chosen if c in claims]  # an incomplete reading is not judged on the claims
    if not chosen:
        return []
    names = list(claims[chosen[0]]["claim"])
    rows = []
    for lab in chosen:
        v = claims[lab].set_index("claim")["verdict"]
        rank = int(np.flatnonzero(table["reading"].to_numpy() == lab)[0]) + 1
        rows.append({"rank": rank, **{f"c{i + 1}": _MARK.get(v.get(n), "?") for i, n in enumerate(names)},
                     "supported": int((v == SUPPORTED).sum()), "contradicted": int((v == CONTRADICTED).sum())})
    legend = "; ".join(f"c{i + 1}: {n}" for i, n in enumerate(names))
    out = ["## Every claim for the top readings and the default\n",
           "With the extra runs each claim needs under the reading (`fpirhc.results.readings_extra`): S supported, "
           f"C contradicted, - not measurable. {legend}.\n", format_markdown(pd.DataFrame(rows)), ""]
    if skipped:
        out += ["Cells a reading cannot make (left out of its claims):\n", *[f"- {s}" for s in sorted(set(skipped))],
                ""]
    return out


def _delay_section(table) -> list:
    """fig4's signed delay per constraint velocity x scale (the paper's cause for Fig. 4's delay)."""
    keys = ("constraint.velocity", "constraint.scale")
    if not all(k in table.columns for k in keys) or "delay_fig4" not in table:
        return []
    t = table.assign(lagging=(table["delay_q1_fig4"] > 0) & (table["delay_q2_fig4"] > 0))
    g = t.groupby(list(keys)).agg(readings=("reading", "size"), mean_delay_fig4=("delay_fig4", "mean"),
                                  min_delay_fig4=("delay_fig4", "min"), max_delay_fig4=("delay_fig4", "max"),
                                  both_dofs_lag=("lagging", "sum")).reset_index()
    return ["## Fig. 4's delay, signed, by the constraint's keys\n",
            "The mean over the DoFs of fig4's signed delay of q behind qN [s] over the readings with each velocity "
            "and scale; `both_dofs_lag`: readings where both DoFs lag (the delay claim also needs a mean lag above "
            "5 ms).\n", format_markdown(g), ""]


def _answer(table, claims) -> list:
    r = reproduces(table)
    if not r.get("n"):
        return ["## The answer from the measured space\n", "No reading has every scenario run.", ""]
    out = ["## The answer from the measured space\n",
           f"- best fidelity: {r['best_fidelity']:.3g}; readings with every figure quantity inside its axis: "
           f"{r['n_all_inside']} of {r['n']}",
           f"- most claims supported of the {r['claims_measured']} a reading's own runs measure: {r['most_claims']}; "
           f"readings supporting all of them: {r['n_all_claims']}",
           f"- readings with both (every quantity inside and every measured claim supported): {len(r['both'])}"
           + (": " + "; ".join(r["both"][:5]) if r["both"] else ""), ""]
    base_never, full_never = [], []
    names = next(iter(claims.values()))["claim"] if claims else []
    for name in names:
        verdicts = [cl.set_index("claim")["verdict"].get(name) for cl in claims.values()]
        n_sup = sum(v == SUPPORTED for v in verdicts)
        n_con = sum(v == CONTRADICTED for v in verdicts)
        n_meas = n_sup + n_con
        if n_meas and not n_sup:
            (base_never if n_meas == len(verdicts) else full_never).append(
                f"- {name}: contradicted by all {n_meas} readings that measure it")
    out += ["### What no reading reproduces\n",
            *(base_never or ["- every claim measured on the whole space is supported by some reading"]),
            *(["", "Of the claims measured on the top readings and the default only (their extra runs):"] + full_never
              if full_never else []), ""]
    return out
