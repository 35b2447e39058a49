"""Parquet result store: one folder, three datasets, one file per run and dataset.

Layout (``store`` defaults to ``./results``; see :func:`resolve_store`)::

    store/
      runs/<run_id>.parquet       one row: config, status, error, traceback, summary, provenance
      steps/<run_id>.parquet      Result.steps + run_id
      horizons/<run_id>.parquet   Result.horizons + run_id (F_opt, lambda_opt, eigenvalues: list<double>)
      locks/<run_id>.lock         held while a job computes that run (JSON: pid, host, time; runs.locks)
      index/runs.parquet          the compacted runs index: every runs row in one file (fpirhc.runs.index)

Rules that make it safe for parallel jobs and killed jobs:

* The run id is a stable hash of the resolved :class:`~fpirhc.runs.config.SimulationConfig`
  (:func:`run_id`): the same configuration always lands in the same three files, and a different
  one never does.
* A job takes the run's lock before writing (:meth:`Store.lock`), so two jobs never write the same file.
  A lock is created atomically with its holder written (:mod:`fpirhc.runs.locks`): it is never empty.
* Every file is written under a temporary hidden name (``.<name>.<pid>.tmp``) in the same folder and
  :func:`os.replace`-d into place. The ``runs`` file is written last: it is the commit marker. A run
  without a ``runs`` file does not exist for the readers; a killed writer leaves at most a hidden
  ``.tmp`` file, which readers never open and the next writer of that run deletes.
* The runs row records the SHA-256 and size of the steps and horizons files (``steps_sha256``,
  ``steps_bytes``, ``horizons_sha256``, ``horizons_bytes``); a run is complete (:meth:`Store.check`) only
  if both files still match them, so a damaged or truncated file is recomputed, never reported ``cached``.
* Readers skip (with a warning naming it) any file they cannot read. The runs table comes from the
  compacted index (rebuilt atomically at the end of every sweep and by ``python -m fpirhc.store
  compact``) plus every runs file the index does not cover unchanged, so a sweep killed before
  compaction, or running concurrently, is never missed (:mod:`fpirhc.runs.index`).

Reading: ``Store(path).runs(status="ok", horizon=[6, 10], where={"optimizer.iterations": 21})`` and
``.steps(...)`` / ``.horizons(...)`` with the same filters (they select runs by their ``runs`` columns);
module functions :func:`read_runs`, :func:`read_steps`, :func:`read_horizons` do the same for a path.
Filters on scalar columns are applied in Arrow before the conversion to pandas; steps and horizons of the
selected runs are read in one ``pyarrow.dataset`` scan of their files.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import os
import socket
import warnings
from pathlib import Path
from typing import Iterable, Optional

import pandas as pd
import pyarrow.parquet as pq

from . import tables as _tables
from .index import read_runs_table
from .locks import LockHeld, hold as _hold_lock
from .provenance import SIMULATION_MODULES, code_fingerprint, git_commit, run_id, source_fingerprint  # noqa: F401

__all__ = ["DATASETS", "STORE_ENV", "resolve_store", "run_id", "Store", "read_runs", "read_steps",
           "read_horizons", "git_commit", "LockHeld", "check_writable"]

DATASETS = ("runs", "steps", "horizons")
STORE_ENV = "FPIRHC_STORE"
WRITE_DELAY_ENV = "FPIRHC_TEST_WRITE_DELAY"
"""Test-only: seconds to pause in the middle of writing each steps/horizons file (to kill a job mid-write)."""



def resolve_store(path=None) -> Path:
    """The store folder: ``path``, else env ``FPIRHC_STORE``, else ``./results`` (absolute, not created)."""
    if path is None or str(path) == "":
        path = os.environ.get(STORE_ENV) or "results"
    return Path(path).expanduser().absolute()


def check_writable(path) -> str:
    """Why a sweep could not write the store folder ``path`` ('' if it can); creates nothing.

    The folder (or, if it does not exist yet, its nearest existing parent) must be a writable folder,
    and so must each of its dataset folders that exists.
    """
    path = Path(path)
    probe = path
    while not probe.exists():
        if probe.is_symlink():
            return f"{probe} is a broken symbolic link"
        probe = probe.parent
    if not probe.is_dir():
        return f"{probe} is not a folder"
    dirs = [probe] + ([path / d for d in DATASETS + ("locks", "index") if (path / d).exists()] if probe == path else [])
    for d in dirs:
        if not d.is_dir():
            return f"{d} is not a folder"
        if not os.access(d, os.W_OK | os.X_OK):
            return f"{d} is not writable" + (" (read-only file system)" if _read_only_fs(d) else "")
    return ""


def _read_only_fs(d: Path) -> bool:
    try:
        return bool(os.statvfs(d).f_flag & os.ST_RDONLY)
    except OSError:
        return False


_VERIFIED: dict = {}
"""{(runs file, code): the files' signature when they last verified complete} (:meth:`Store.check`)."""


def _now() -> pd.Timestamp:
    return pd.Timestamp(_dt.datetime.now(_dt.timezone.utc))


class Store:
    """A result store folder (see the module docstring for the layout and the rules)."""

    def __init__(self, path=None):
        self.path = resolve_store(path)

    def __repr__(self):
        return f"Store({str(self.path)!r})"

    # ---------------------------------------------------------------- paths
    def file(self, dataset: str, rid: str) -> Path:
        if dataset not in DATASETS:
            raise ValueError(f"dataset={dataset!r} unknown; allowed: {', '.join(DATASETS)}")
        return self.path / dataset / f"{rid}.parquet"

    def _lockfile(self, rid: str) -> Path:
        return self.path / "locks" / f"{rid}.lock"

    def files(self, dataset: str) -> list[Path]:
        """The committed-looking files of a dataset (final names only; hidden temp files excluded)."""
        d = self.path / dataset
        if not d.is_dir():
            return []
        return sorted(p for p in d.iterdir() if p.suffix == ".parquet" and not p.name.startswith("."))

    # ---------------------------------------------------------------- writing
    @contextlib.contextmanager
    def lock(self, rid: str, force: bool = False):
        """Hold the lock of run ``rid`` (raises :class:`LockHeld` if a live job holds it; :mod:`fpirhc.runs.locks`).

        The lock file is created atomically with its holder (pid, host, time) written; a lock whose holder
        on this host is dead is taken over; one from another host is honoured unless ``force``.
        """
        with _hold_lock(self._lockfile(rid), rid, force=force) as path:
            yield path

    def _clean_temps(self, rid: str):
        for ds in DATASETS:
            d = self.path / ds
            if d.is_dir():
                for p in d.glob(f".{rid}.parquet.*.tmp"):
                    with contextlib.suppress(OSError):
                        p.unlink()

    def uncommit(self, rid: str):
        """Remove the ``runs`` row of ``rid`` (first step of recomputing it: readers stop seeing the run)."""
        with contextlib.suppress(FileNotFoundError):
            self.file("runs", rid).unlink()

    def write(self, rid: str, row: dict, steps: Optional[pd.DataFrame] = None,
              horizons: Optional[pd.DataFrame] = None):
        """Write one run: steps and horizons first, the runs row last (the commit marker).

        Call it while holding :meth:`lock`. ``row`` is the runs row (``run_id`` is set here, and the
        checksums ``<ds>_sha256`` / ``<ds>_bytes`` of the steps and horizons files written).
        """
        self._clean_temps(rid)
        self.uncommit(rid)
        delay = float(os.environ.get(WRITE_DELAY_ENV, "0") or 0)
        sums = {}
        for ds, df in (("steps", steps), ("horizons", horizons)):
            if df is None:
                with contextlib.suppress(FileNotFoundError):
                    self.file(ds, rid).unlink()
                continue
            sha, size = _tables.write_file(_tables.data_table(df, rid), self.file(ds, rid), delay)
            sums.update({f"{ds}_sha256": sha, f"{ds}_bytes": size})
        _tables.write_file(_tables.row_table({**row, **sums, "run_id": rid}), self.file("runs", rid))

    # ---------------------------------------------------------------- reading
    def _read(self, path: Path) -> Optional[pd.DataFrame]:
        try:
            return pq.read_table(path).to_pandas()
        except Exception as e:  # noqa: BLE001 - any unreadable file is skipped, named
            warnings.warn(f"fpirhc.store: skipping unreadable file {path}: {type(e).__name__}: {e}", stacklevel=3)
            return None

    def run_row(self, rid: str) -> Optional[dict]:
        """The runs row of ``rid`` as a dict, or None if the run is not committed (or unreadable)."""
        p = self.file("runs", rid)
        if not p.exists():
            return None
        df = self._read(p)
        if df is None or not len(df):
            return None
        return df.iloc[0].to_dict()

    def damage(self, rid: str, row: dict) -> str:
        """Why the steps/horizons files of a committed run are not the ones written ('' if they verify).

        Each file is checked against the checksum and size in its runs row (a row written before checksums
        were recorded: the file is decoded instead). A failed run has no files to check.
        """
        if row.get("status") == "failed":
            return ""
        for ds in ("steps", "horizons"):
            why = _tables.check_file(self.file(ds, rid), row.get(f"{ds}_sha256"), row.get(f"{ds}_bytes"))
            if why:
                return f"{ds} file {why}"
        return ""

    def _signature(self, rid: str):
        """(size, mtime_ns, inode) of the run's three files, or None if one is missing."""
        try:
            return tuple((st.st_size, st.st_mtime_ns, st.st_ino) for st in
                         (self.file(ds, rid).stat() for ds in ("runs", "steps", "horizons")))
        except OSError:
            return None

    def check(self, rid: str, code: Optional[str] = None) -> tuple[bool, str]:
        """``(complete, why not)``: complete = a committed ``ok`` row (computed by ``code`` if given) whose
        files verify. ``why not`` is '' for a run never committed.

        A run verified complete earlier in this process is not hashed again while its three files keep their
        size, modification time and inode (a sweep asks twice: to plan its pool, then per job).
        """
        p = self.file("runs", rid)
        if not p.exists():
            return False, ""
        key = (str(p.resolve()), code)
        sig = self._signature(rid)
        if sig is not None and _VERIFIED.get(key) == sig:
            return True, ""
        try:
            df = pq.read_table(p).to_pandas()
            row = df.iloc[0].to_dict()
        except Exception as e:  # noqa: BLE001
            return False, f"runs file unreadable ({type(e).__name__})"
        why = self.damage(rid, row)
        if why:
            return False, why
        if row.get("status") != "ok":
            return False, f"previous result {row.get('status')}"
        if code is not None and row.get("code") != code:
            return False, "computed by other simulation code"
        if sig is not None and sig == self._signature(rid):
            _VERIFIED[key] = sig
        return True, ""

    def is_complete(self, rid: str, code: Optional[str] = None) -> bool:
        """True if ``rid`` has a committed ``ok`` runs row and steps and horizons files that verify.

        With ``code`` (a :func:`code_fingerprint`), the row must also have been computed by that code.
        """
        return self.check(rid, code)[0]

    def runs(self, where: Optional[dict] = None, **filters) -> pd.DataFrame:
        """All committed runs, one row each, filtered by column values.

        ``filters``: ``column=value`` or ``column=[values]`` (one of); ``where``: the same for dotted
        column names, e.g. ``{"optimizer.iterations": 21, "cost.alpha_c": [6, 8]}``. List-valued config
        columns (``plant.m``, ``q0_offset``, ...) hold tuples.
        """
        filters = {**(where or {}), **filters}
        table, left = read_runs_table(self.path)
        if table is not None and filters:
            names = set(table.column_names).union(*(t.column_names for t in left))
            _tables.check_columns(names, filters, empty=False)
            table = _tables.push_down(table, filters)
        out = _tables.filter_frame(_tables.runs_frame(table, left), filters)
        return out.sort_values(["run_id"], kind="stable").reset_index(drop=True)

    def _dataset(self, dataset: str, run_ids, where, filters) -> pd.DataFrame:
        if run_ids is None:
            run_ids = self.runs(where=where, **filters)["run_id"].tolist()
        elif where or filters:
            keep = set(self.runs(where=where, **filters)["run_id"])
            run_ids = [r for r in _as_list(run_ids) if r in keep]
        else:
            run_ids = _as_list(run_ids)
        paths = []
        for rid in dict.fromkeys(run_ids):
            p = self.file(dataset, rid)
            if not p.exists():
                row = self.run_row(rid)
                if row is not None and row.get("status") != "failed":  # a failed run has no tables
                    warnings.warn(f"fpirhc.store: run {rid} has no {dataset} file ({p})", stacklevel=3)
                continue
            paths.append(p)
        out = _tables.read_dataset(paths, stacklevel=4)
        if out is None:
            return pd.DataFrame({"run_id": pd.Series(dtype="str")})
        return out[["run_id"] + [c for c in out.columns if c != "run_id"]]

    def steps(self, run_ids=None, where: Optional[dict] = None, **filters) -> pd.DataFrame:
        """Per-step tables of the selected committed runs (``run_ids`` and/or runs-column filters)."""
        return self._dataset("steps", run_ids, where, filters)

    def horizons(self, run_ids=None, where: Optional[dict] = None, **filters) -> pd.DataFrame:
        """Per-horizon tables (list cells ``F_opt``, ``lambda_opt``, ``eigenvalues`` come back as ndarrays)."""
        return self._dataset("horizons", run_ids, where, filters)


def _as_list(v) -> list:
    if isinstance(v, str):
        return [v]
    return list(v)


def read_runs(store=None, where: Optional[dict] = None, **filters) -> pd.DataFrame:
    """:meth:`Store.runs` of ``store`` (default :func:`resolve_store`)."""
    return Store(store).runs(where=where, **filters)


def read_steps(store=None, run_ids=None, where: Optional[dict] = None, **filters) -> pd.DataFrame:
    """:meth:`Store.steps` of ``store``."""
    return Store(store).steps(run_ids=run_ids, where=where, **filters)


def read_horizons(store=None, run_ids=None, where: Optional[dict] = None, **filters) -> pd.DataFrame:
    """:meth:`Store.horizons` of ``store``."""
    return Store(store).horizons(run_ids=run_ids, where=where, **filters)


def result_row(config, result=None, *, status: str, error: str = "", traceback: str = "",
               started=None, finished=None, overrides: Iterable[str] = ()) -> dict:
    """The runs row for a job: config (flattened), status, error, summary (without status/message), provenance."""
    from .. import __version__
    from .config import flatten

    row: dict = {"status": str(status), "error": error or "", **flatten(config)}
    if result is not None:
        row.update({k: v for k, v in result.summary.items() if k not in ("status", "message")})
    row.update({"started": started or _now(), "finished": finished or _now(), "pid": os.getpid(),
                "host": socket.gethostname(), "version": __version__, "git_commit": git_commit(),
                "code": code_fingerprint(),
                "overrides": " ".join(overrides), "traceback": traceback or ""})
    return row
