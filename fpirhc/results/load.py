"""Loading runs: a store (or ``Result`` objects) into pandas frames, and the run of a scenario preset.

The frames have the store's columns (see :mod:`fpirhc.runs.store`):

runs
    one row per run: ``run_id``, ``status``, every config value under its dotted name
    (``scenario``, ``horizon``, ``optimizer.iterations``, ...), every scalar of ``Result.summary``
    (``rms_error``, ``delay_q1``, ``grad_ratio_median``, ...), provenance (``version``, ...).
steps / horizons
    the :class:`~fpirhc.method.result.Result` tables plus ``run_id``.

:func:`load` (a store -> :class:`Frames`), :func:`from_results` (``Result`` objects -> the same frames, no
store needed), :func:`tidy_steps` (per-DoF columns -> long format), :func:`select_run` (the run of a
scenario preset), :func:`run_config` (the config a runs row was made with).
"""
from __future__ import annotations

import warnings

from dataclasses import dataclass
from functools import lru_cache
from typing import Mapping, Optional

import numpy as np
import pandas as pd

from .. import __version__
from ..runs.config import LATER_KEYS, SimulationConfig, apply_overrides, flatten
from ..runs.scenarios import SCENARIOS
from .fidelity import with_fidelity

__all__ = ["Frames", "load", "from_results", "runs_row", "tidy_steps", "config_columns", "select_run", "run_config",
           "check_files", "UNREADABLE"]

UNREADABLE = "unreadable"
"""The status :func:`check_files` gives a committed run whose steps or horizons file cannot be read."""

_SUMMARY_DROP = ("status", "message")


@dataclass
class Frames:
    """The three tables of a store (or of some runs): runs, steps, horizons (steps/horizons may be None)."""

    runs: pd.DataFrame
    steps: Optional[pd.DataFrame] = None
    horizons: Optional[pd.DataFrame] = None

    def run(self, run_id: str) -> tuple[pd.DataFrame, pd.DataFrame]:
        """(steps, horizons) of one run (columns another run recorded and this one did not are dropped)."""
        s = self.steps[self.steps["run_id"] == run_id] if self.steps is not None else None
        h = self.horizons[self.horizons["run_id"] == run_id] if self.horizons is not None else None
        if s is not None:
            s = s.dropna(axis=1, how="all").reset_index(drop=True)
        if h is not None:
            h = h.reset_index(drop=True)
        return s, h


def config_columns(runs: Optional[pd.DataFrame] = None) -> list[str]:
    """The dotted config column names (``fpirhc.runs.config.flatten``), restricted to ``runs`` if given."""
    cols = list(flatten(SimulationConfig()))
    return [c for c in cols if runs is None or c in runs.columns]


def load(store=None, steps: bool = True, horizons: bool = True, where: Optional[dict] = None,
         **filters) -> Frames:
    """Read a store into :class:`Frames`.

    ``store`` is a path (default: ``fpirhc.store.resolve_store()``: ``$FPIRHC_STORE`` or ``./results``);
    ``where`` / ``filters`` select runs as in ``fpirhc.store.Store.runs``. Steps and horizons are read only
    for the selected runs (pass ``steps=False`` / ``horizons=False`` to skip them). The runs table gains the
    fidelity columns of :func:`fpirhc.results.fidelity.with_fidelity`.
    """
    from ..runs import store as _store  # the store module is optional for everything else here

    st = _store.Store(_store.resolve_store(store))
    runs = st.runs(where=where, **filters)
    runs = runs.sort_values("run_id", kind="stable").reset_index(drop=True) if len(runs) else runs
    runs = with_fidelity(runs)
    ids = list(runs["run_id"]) if len(runs) else []
    s = st.steps(run_ids=ids) if steps and ids else None
    h = st.horizons(run_ids=ids) if horizons and ids else None
    return Frames(runs, s, h)


def check_files(runs: pd.DataFrame, store=None, datasets=("steps", "horizons")) -> pd.DataFrame:
    """A copy of ``runs`` in which every run whose stored tables cannot be read has status ``unreadable``.

    Each steps and horizons file of a run that is not ``failed`` (failed runs have no tables) is read in full
    (a damaged page fails even when the footer is intact); a missing or unreadable file sets ``status`` to
    :data:`UNREADABLE` and ``error`` to one line saying which file and why. Nothing is written.
    """
    from ..runs import store as _store

    st = _store.Store(_store.resolve_store(store))
    out = runs.copy()
    bad = st.unreadable(out, datasets) if len(out) and "run_id" in out.columns else {}
    for i, rid in zip(out.index, out["run_id"] if bad else ()):
        if rid in bad:
            out.loc[i, "status"] = UNREADABLE
            out.loc[i, "error"] = bad[rid]
    lost = []  # runs whose runs file cannot be read: counted as unreadable, never left out
    for row, why in st.lost_rows():
        if row is None:
            warnings.warn(f"fpirhc.store: {why}; python -m fpirhc.store verify lists it", stacklevel=2)
            continue
        lost.append({k: v for k, v in row.items() if not str(k).startswith("_file")} |
                    {"status": UNREADABLE, "error": why})
    if lost:
        extra = pd.DataFrame(lost)
        if len(out.columns):
            extra = extra[[c for c in extra.columns if c in out.columns or c in ("run_id", "status", "error")]]
        out = pd.concat([out, extra], ignore_index=True, sort=False) if len(out) else extra
    return out


def trusted(runs: pd.DataFrame, store=None) -> tuple[pd.DataFrame, dict]:
    """``(runs without the damaged ones, {run id: why})``: the runs of ``runs`` whose row and tables are the ones
    written (:func:`check_files`); a result computed from the others would be computed from numbers nobody
    stored, so the paper's figures, tables and claims leave them out (a claim they alone could measure becomes
    "not measurable"), and say which."""
    if not len(runs) or "run_id" not in runs.columns:
        return runs, {}
    checked = check_files(runs, store)
    bad = checked[checked["status"] == UNREADABLE]
    mine = set(runs["run_id"])  # not the rows check_files adds for runs files it cannot read
    why = {str(r): str(e) for r, e in zip(bad["run_id"], bad["error"]) if r in mine}
    return (runs[~runs["run_id"].isin(why)].reset_index(drop=True) if why else runs), why


def runs_row(result, run_id: str) -> dict:
    """One runs-table row (the store contract's columns, without provenance) for a ``Result``."""
    row = {"run_id": run_id, "status": result.status.value, "error": result.message or None}
    if result.config is not None:
        row.update(flatten(result.config))
    row.update({k: v for k, v in result.summary.items() if k not in _SUMMARY_DROP})
    row["version"] = __version__
    return row


def from_results(results: Mapping[str, object]) -> Frames:
    """Frames for ``{run_id: Result}`` -- the same shape a store gives, without a store."""
    rows, steps, hors = [], [], []
    for rid, res in results.items():
        rows.append(runs_row(res, rid))
        steps.append(res.steps.assign(run_id=rid))
        hors.append(res.horizons.assign(run_id=rid))
    runs = pd.DataFrame(rows)
    s = pd.concat(steps, ignore_index=True) if steps else None
    h = pd.concat([x for x in hors if len(x)], ignore_index=True) if any(len(x) for x in hors) else None
    return Frames(runs, s, h)


def tidy_steps(steps: pd.DataFrame) -> pd.DataFrame:
    """Per-DoF columns (``q1``, ``q2``, ``F_opt1``, ...) -> long format with a ``dof`` column.

    Output columns: ``run_id`` (if present), ``t``, ``horizon``, ``dof`` (1..D) and one column per quantity
    (``q``, ``d1q``, ``r``, ``r_des``, ``r_def``, ``r_est``, ``qN``, ``q_track``, ``q_opt``, ``q_est``, ``F``,
    ``F_opt``, ``lam``; those the run did not record are absent).
    """
    keys = [c for c in ("run_id", "t", "horizon") if c in steps.columns]
    dofs = sorted({int(c[1:]) for c in steps.columns if c[:1] == "q" and c[1:].isdigit()})
    parts = []
    for j in dofs:
        cols = {c: c[: -len(str(j))] for c in steps.columns
                if c not in keys and c.endswith(str(j)) and not c[: -len(str(j))][-1:].isdigit()}
        part = steps[keys + list(cols)].rename(columns=cols)
        part.insert(len(keys), "dof", j)
        parts.append(part)
    out = pd.concat(parts, ignore_index=True)
    return out.sort_values([*(k for k in ("run_id",) if k in keys), "dof", "t"], kind="stable").reset_index(drop=True)


_NO_DEFAULT = object()


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and np.isnan(v))


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple, np.ndarray)) or isinstance(b, (list, tuple, np.ndarray)):
        try:
            x, y = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
        except (TypeError, ValueError):
            return False
        return x.shape == y.shape and bool(np.allclose(x, y, rtol=1e-12, atol=0))
    if a is None or b is None:
        return a is None and b is None
    if isinstance(a, (bool, np.bool_)) or isinstance(b, (bool, np.bool_)):
        return str(a).lower() == str(b).lower()
    if isinstance(a, (int, float, np.number)) and isinstance(b, (int, float, np.number)):
        return bool(np.isclose(float(a), float(b), rtol=1e-12, atol=0))
    return str(a) == str(b)


def _hashable(v):
    return tuple(v) if isinstance(v, (list, tuple, np.ndarray)) else v


@lru_cache(maxsize=4096)
def _wanted(scenario: str, T, overrides: tuple) -> dict:
    ov = {k: (list(v) if isinstance(v, tuple) else v) for k, v in overrides}
    return flatten(apply_overrides(SCENARIOS[scenario], {**ov, **({"T": T} if T is not None else {})}))


@lru_cache(maxsize=64)
def _config_columns(columns: tuple) -> list[str]:
    return config_columns(pd.DataFrame(columns=list(columns)))


def select_run(runs: pd.DataFrame, scenario: str, T: Optional[float] = None, **overrides) -> Optional[pd.Series]:
    """The runs row of preset ``scenario`` with ``overrides`` (dotted keys as ``simulate`` takes them).

    Every config column present in ``runs`` must equal the preset's value, except ``T`` when ``T`` is None
    (then the longest stored run is taken); ``T="preset"`` asks for the preset's own simulated time. A key
    added to the schema later (``LATER_KEYS``) is missing in rows stored before it: those ran its default.
    Ties are broken by ``run_id``; None when nothing matches.
    """
    if runs is None or not len(runs) or "scenario" not in runs.columns:
        return None
    if isinstance(T, str) and T == "preset":
        T = SCENARIOS[scenario].T
    cand = runs[runs["scenario"].astype(str) == scenario]
    if T is not None and "T" in cand.columns and len(cand):  # the cheap columns first: most selections end here
        cand = cand[np.isclose(pd.to_numeric(cand["T"], errors="coerce"), float(T), rtol=1e-12, atol=0)]
    if not len(cand):
        return None
    want = _wanted(scenario, T, tuple(sorted((k, _hashable(v)) for k, v in overrides.items())))
    for col in _config_columns(tuple(runs.columns)):
        if not len(cand):
            break
        if col == "T" and T is None:
            continue
        old = LATER_KEYS.get(col, _NO_DEFAULT)
        cand = cand[[_same(old if old is not _NO_DEFAULT and _missing(v) else v, want[col]) for v in cand[col]]]
    if not len(cand):
        return None
    cand = cand.assign(_T=pd.to_numeric(cand["T"], errors="coerce") if "T" in cand else 0.0)
    cand = cand.sort_values(["_T", "run_id"], ascending=[False, True], kind="stable")
    return cand.iloc[0].drop(labels=["_T"])


def run_config(row: Mapping) -> SimulationConfig:
    """The :class:`SimulationConfig` a runs row was made with (from its dotted config columns)."""
    keys = config_columns()
    vals = {}
    for k in keys:
        if k in row:
            v = row[k]
            if isinstance(v, np.ndarray):
                v = v.tolist()
            elif isinstance(v, np.generic):
                v = v.item()
            vals[k] = v
    return apply_overrides(SimulationConfig(), vals)
