"""The outcome of one run: per-step and per-horizon tables, status and summary metrics.

Column names (D degrees of freedom, j = 1..D; ``r`` is the response q^(n), i.e. q'' for the paper):

steps
    ``t``, ``horizon``, ``q{j}``, ``d1q{j}`` .. ``d{n-1}q{j}`` (the state), ``r{j}`` (realised response),
    ``r_des{j}``, ``r_def{j}``, ``r_est{j}`` (tracked trajectory's n-th difference), ``qN{j}``,
    ``q_track{j}``, ``q_opt{j}``, ``q_est{j}``, ``F{j}`` (applied), ``F_opt{j}``, ``lam{j}``.
horizons
    ``horizon``, ``t``, ``grad_before``, ``grad_after``, ``iterations``, ``residual_norm``, ``cost``,
    ``opt_status``, ``grad_evals``, ``F_opt``, ``lambda_opt``, ``eigenvalues`` (list cells).
"""
from __future__ import annotations

import enum
from typing import Optional

import numpy as np
import pandas as pd

__all__ = ["Status", "Result", "tracking_delay", "tracking_delays", "summarize", "LIST_COLUMNS"]


class Status(str, enum.Enum):
    """How a run ended."""

    OK = "ok"
    """Ran to the end time."""
    DIVERGED = "diverged"
    """Left finite values or the bound; what was recorded up to then is kept."""
    FAILED = "failed"
    """Raised an exception (set by the sweep runner, which records the traceback)."""


def tracking_delay(reference, signal, dt: float, max_lag: float = 1.0) -> float:
    """Delay [s] of ``signal`` behind ``reference``: the lag of the largest cross-correlation.

    The correlation at each lag is the Pearson coefficient over the overlapping samples (so neither
    the shrinking overlap nor the edges bias the estimate toward small lags). Positive when
    ``signal`` lags. Searched over |lag| <= max_lag; NaN for too short or flat signals.
    """
    return float(tracking_delays(np.asarray(reference, float)[None, :], np.asarray(signal, float)[None, :], dt,
                                 max_lag)[0])


def tracking_delays(reference: np.ndarray, signal: np.ndarray, dt: float, max_lag: float = 1.0) -> np.ndarray:
    """:func:`tracking_delay` of each row of ``signal`` (D, n) behind the same row of ``reference``, at once.

    Every reduction runs along the rows (the contiguous axis), as the one-row computation does, so each delay
    is the same number as :func:`tracking_delay` of that row alone.
    """
    A = np.ascontiguousarray(reference, float)
    B = np.ascontiguousarray(signal, float)
    D, n = A.shape
    out = np.full(D, np.nan)
    L = min(int(round(max_lag / dt)), n // 2)
    if L < 1:
        return out
    ok = (np.ptp(A, axis=1) != 0) & (np.ptp(B, axis=1) != 0)
    if not ok.any():
        return out
    A = A[ok] - A[ok].mean(axis=1, keepdims=True)
    B = B[ok] - B[ok].mean(axis=1, keepdims=True)
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    xc = np.fft.irfft(np.conj(np.fft.rfft(A, nfft, axis=1)) * np.fft.rfft(B, nfft, axis=1), nfft, axis=1)
    k = A.shape[0]
    z = np.zeros((k, 1))
    ca, cb = np.hstack([z, np.cumsum(A, axis=1)]), np.hstack([z, np.cumsum(B, axis=1)])
    ca2, cb2 = np.hstack([z, np.cumsum(A * A, axis=1)]), np.hstack([z, np.cumsum(B * B, axis=1)])
    lags = np.arange(-L, L + 1)
    m = n - np.abs(lags)
    # lag l >= 0 pairs a[0:n-l] with b[l:n]; l < 0 pairs a[-l:n] with b[0:n+l]
    a0 = np.where(lags >= 0, 0, -lags)
    b0 = np.where(lags >= 0, lags, 0)
    sa, sb = ca[:, a0 + m] - ca[:, a0], cb[:, b0 + m] - cb[:, b0]
    saa, sbb = ca2[:, a0 + m] - ca2[:, a0], cb2[:, b0 + m] - cb2[:, b0]
    sab = xc[:, lags % nfft]
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = (sab - sa * sb / m) / np.sqrt((saa - sa * sa / m) * (sbb - sb * sb / m))
    best = np.where(np.isnan(rho), -np.inf, rho).argmax(axis=1)  # nanargmax, row by row
    res = np.where(np.isfinite(rho).any(axis=1), lags[best] * dt, np.nan)
    out[ok] = res
    return out


def _col(table, name: str) -> np.ndarray:
    return np.asarray(table[name])


def _rows(table) -> int:
    if isinstance(table, pd.DataFrame):
        return len(table)
    return len(next(iter(table.values()))) if len(table) else 0


def summarize(steps, horizons, dof: int, dt: float) -> dict:
    """Scalar metrics of a run (see :class:`Result`); ``steps`` / ``horizons``: DataFrames or dicts of columns."""
    ns, nh = _rows(steps), _rows(horizons)
    out: dict = {"n_steps": int(ns), "n_horizons": int(nh), "t_end": float(_col(steps, "t")[-1]) if ns else 0.0}
    if ns:  # every DoF at once, as rows (D, n): each reduction along a row, as for one DoF alone
        Q, QN, F = (_rows_of(steps, key, dof) for key in ("q", "qN", "F"))
        E = Q - QN
        rms, mx = np.sqrt(np.mean(E * E, axis=1)), np.max(np.abs(E), axis=1)
        delays, fmax = tracking_delays(QN, Q, dt), np.max(np.abs(F), axis=1)
        for j in range(1, dof + 1):
            out[f"rms_error_q{j}"], out[f"max_error_q{j}"] = float(rms[j - 1]), float(mx[j - 1])
            out[f"delay_q{j}"], out[f"max_abs_F{j}"] = float(delays[j - 1]), float(fmax[j - 1])
    else:
        for j in range(1, dof + 1):
            for k in ("rms_error_q", "max_error_q", "delay_q", "max_abs_F"):
                out[f"{k}{j}"] = float("nan")
    out["rms_error"] = float(np.sqrt(np.mean([out[f"rms_error_q{j}"] ** 2 for j in range(1, dof + 1)])))
    gb = _col(horizons, "grad_before").astype(float) if nh else np.array([np.nan])
    ga = _col(horizons, "grad_after").astype(float) if nh else np.array([np.nan])
    with np.errstate(all="ignore"):
        out["grad_before_median"] = float(np.nanmedian(gb)) if np.any(np.isfinite(gb)) else float("nan")
        out["grad_after_median"] = float(np.nanmedian(ga)) if np.any(np.isfinite(ga)) else float("nan")
        ratio = ga / gb
        out["grad_ratio_median"] = float(np.nanmedian(ratio)) if np.any(np.isfinite(ratio)) else float("nan")
        out["grad_reduced_fraction"] = float(np.mean(ga < gb)) if np.any(np.isfinite(ratio)) else float("nan")
    eig = [np.asarray(e, float) for e in (horizons["eigenvalues"] if nh and "eigenvalues" in horizons else [])
           if e is not None and len(e)]
    E = np.concatenate(eig) if eig else np.zeros(0)
    E = E[np.isfinite(E)]  # a horizon whose Jacobian overflowed records nan eigenvalues
    if E.size:
        out["eig_min"] = float(E.min())
        out["eig_max"] = float(E.max())
        pos = E[E > 0]
        out["eig_span_decades"] = float(np.log10(pos.max() / pos.min())) if pos.size else float("nan")
    else:
        out["eig_min"] = out["eig_max"] = out["eig_span_decades"] = float("nan")
    out["max_abs_F"] = float(np.nanmax([out[f"max_abs_F{j}"] for j in range(1, dof + 1)]))
    out.update(_ranges(steps, horizons, dof, ns, nh))
    if nh:
        st = _col(horizons, "opt_status").astype(str)
        out["optimizer_nonfinite"] = int((st == "nonfinite").sum())
        # a converging rule (ipopt, shooting) that stopped short of its tolerance
        out["optimizer_failed"] = int(np.isin(st, ["solver_failed", "not_converged"]).sum())
    else:
        out["optimizer_nonfinite"] = out["optimizer_failed"] = 0
    return out


RANGE_SIGNALS = ("q", "d1q", "r", "F", "F_opt", "lam")
"""Step columns whose range over the run (all DoFs together and per DoF) the summary records, as
``min_<signal>[j]`` / ``max_<signal>[j]``: what the paper's figure axes show (see fpirhc.results.fidelity)."""


def _rows_of(steps, key: str, dof: int) -> np.ndarray:
    """The step columns ``{key}1 .. {key}D`` as rows of one (D, n) float array."""
    return np.stack([_col(steps, f"{key}{j}").astype(float) for j in range(1, dof + 1)])


def _ranges(steps, horizons, dof: int, ns: int, nh: int) -> dict:
    out = {}
    nan = float("nan")
    for sig in RANGE_SIGNALS:
        if ns and all(f"{sig}{j}" in steps for j in range(1, dof + 1)):
            V = _rows_of(steps, sig, dof)
            fin = np.isfinite(V)
            has = fin.any(axis=1)
            lo = np.where(has, np.where(fin, V, np.inf).min(axis=1), np.nan)
            hi = np.where(has, np.where(fin, V, -np.inf).max(axis=1), np.nan)
        else:
            lo = np.array([_range(steps, f"{sig}{j}", ns)[0] for j in range(1, dof + 1)])
            hi = np.array([_range(steps, f"{sig}{j}", ns)[1] for j in range(1, dof + 1)])
        for j in range(1, dof + 1):
            out[f"min_{sig}{j}"], out[f"max_{sig}{j}"] = float(lo[j - 1]), float(hi[j - 1])
        out[f"min_{sig}"] = float(np.nanmin(lo)) if np.isfinite(lo).any() else nan
        out[f"max_{sig}"] = float(np.nanmax(hi)) if np.isfinite(hi).any() else nan
    gb = _col(horizons, "grad_before").astype(float) if nh else np.zeros(0)
    gb = gb[np.isfinite(gb)]
    out["grad_before_max"] = float(gb.max()) if gb.size else nan
    return out


def _range(steps, col: str, ns: int) -> tuple:
    v = _col(steps, col).astype(float) if ns and col in steps else np.zeros(0)
    v = v[np.isfinite(v)]
    return (float(v.min()), float(v.max())) if v.size else (float("nan"), float("nan"))


class Result:
    """One simulation run.

    Attributes
    ----------
    steps : DataFrame, one row per control step (see module docstring for columns).
    horizons : DataFrame, one row per horizon.
    step_columns, horizon_columns : the same tables as ``{column: array}`` (list columns of the horizons: a
        sequence of 1-D arrays); the DataFrames are built from them on first use, so a sweep that stores a
        run's tables (as Arrow, from these columns) never builds them.
    status : Status
    message : str, why the run stopped early (empty when ``ok``).
    summary : dict of scalars: per-DoF ``rms_error_q{j}``, ``max_error_q{j}`` (against the nominal),
        ``delay_q{j}`` [s] (cross-correlation), ``max_abs_F{j}``; ``grad_before_median``,
        ``grad_after_median``, ``grad_ratio_median``, ``eig_min``, ``eig_max``,
        ``eig_span_decades``, ``max_abs_F``, ``wall_time`` [s], ``status``, counters.
    config : the resolved configuration (a :class:`~fpirhc.runs.config.SimulationConfig`) or None.
    loop_time : seconds spent in the compiled loop (the rest of ``wall_time`` is Python around it).

    ``steps`` and ``horizons`` may be given as DataFrames or as dicts of columns.
    """

    def __init__(self, steps, horizons, status: Status, message: str = "", wall_time: float = 0.0, dof: int = 2,
                 dt: float = 1e-3, config: object = None, horizon_columns: Optional[list] = None):
        self._steps, self._horizons = steps, horizons
        self._horizon_names = horizon_columns
        self.status, self.message, self.wall_time = status, message, wall_time
        self.dof, self.dt, self.config = dof, dt, config
        self.loop_time = float(wall_time)
        """Seconds spent in the compiled loop (the closed loop sets it; else the wall time)."""
        self.summary = summarize(steps, horizons, dof, dt)
        self.summary["wall_time"] = float(wall_time)
        self.summary["status"] = status.value
        self.summary["message"] = message

    @property
    def steps(self) -> pd.DataFrame:
        if not isinstance(self._steps, pd.DataFrame):
            self._steps = pd.DataFrame(self._steps)
        return self._steps

    @property
    def horizons(self) -> pd.DataFrame:
        if not isinstance(self._horizons, pd.DataFrame):
            cols = {k: (list(v) if k in LIST_COLUMNS else v) for k, v in self._horizons.items()}
            self._horizons = pd.DataFrame(cols, columns=self._horizon_names or list(cols))
        return self._horizons

    @property
    def step_columns(self):
        """The steps table as ``{column: array}`` (or the DataFrame it was given as)."""
        return self._steps

    @property
    def horizon_columns(self):
        """The horizons table as ``{column: array or list of arrays}`` (or the DataFrame it was given as)."""
        return self._horizons

    @property
    def success(self) -> bool:
        return self.status is Status.OK

    def __repr__(self):
        s = self.summary
        return (f"Result(status={self.status.value!r}, steps={s['n_steps']}, horizons={s['n_horizons']}, "
                f"rms_error={s['rms_error']:.4g}, wall_time={s['wall_time']:.2f}s)")


LIST_COLUMNS = ("F_opt", "lambda_opt", "eigenvalues")
"""The horizons' list columns (one 1-D array per horizon)."""
