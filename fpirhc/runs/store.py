"""Parquet result store: one folder, three datasets, runs committed in batches.

Layout (``store`` defaults to ``./results``; see :func:`resolve_store`)::

    store/
      runs/<batch>.parquet        one row per run of the batch: config, status, error, summary, provenance
      steps/<batch>.parquet       the steps of the batch's runs (one row group a run) + run_id
      horizons/<batch>.parquet    the horizons of the batch's runs (F_opt, lambda_opt, eigenvalues: list<double>)
      locks/<run_id>.lock         held while a job computes that run (JSON: pid, host, time; runs.locks)
      index/seg-<time>.parquet    the runs index: copies of the runs rows (fpirhc.runs.index)

A store of the first layout (``runs/<run_id>.parquet``, one file per run and dataset, and
``index/runs.parquet``) is read as it is: its files are batches of one run, named by the run id.

Rules that make it safe for parallel jobs and killed jobs:

* The run id is a stable hash of the resolved :class:`~fpirhc.runs.config.SimulationConfig`
  (:func:`run_id`). A run committed twice (a recompute) keeps its newest row; the old files are deleted
  by compaction only once the new row is committed, so a recompute never leaves neither.
* A job takes the run's lock before computing it (:meth:`Store.lock`, :meth:`Store.lock_many`), so two
  sweeps never compute the same run at once.
* A batch is committed whole or not at all (:mod:`fpirhc.runs.batch`): data files first, the runs file
  last, each under a temporary name, fsynced and renamed into place.
* Each runs row records the SHA-256 and size of the data files holding its tables (``steps_sha256``,
  ``steps_bytes``, ``horizons_sha256``, ``horizons_bytes``); a run is complete (:meth:`Store.check`) only
  if they still match, so a damaged or truncated file is recomputed, never reported ``cached``. Every
  Parquet page carries a CRC, checked on every read.
* What a run records is its ``record`` level (``full``: runs row, horizons and steps; ``horizons``; or
  ``summary``: the runs row only) with steps kept every ``record_every``-th step; the summary metrics are
  computed from the whole run before anything is dropped, so they are the same at every level.
* Readers skip (with a warning naming it) any file they cannot read.

Reading: ``Store(path).runs(status="ok", horizon=[6, 10], where={"optimizer.iterations": 21})`` and
``.steps(...)`` / ``.horizons(...)`` with the same filters (they select runs by their ``runs`` columns);
module functions :func:`read_runs`, :func:`read_steps`, :func:`read_horizons` do the same for a path.
Filters on scalar columns are applied in Arrow before the conversion to pandas; the steps and horizons of
the selected runs are read from their batch files only, skipping the other runs' row groups.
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
import pyarrow.compute as pc

from . import filters as _filters
from . import tables as _tables
from .batch import BatchItem, write_batch as _write_batch
from .catalog import Catalog, covers, data_path
from .index import read_runs_table
from .locks import LockHeld, hold as _hold_lock, hold_many as _hold_many
from .provenance import SIMULATION_MODULES, code_fingerprint, git_commit, run_id, source_fingerprint  # noqa: F401

__all__ = ["DATASETS", "STORE_ENV", "resolve_store", "run_id", "Store", "read_runs", "read_steps",
           "read_horizons", "git_commit", "LockHeld", "check_writable", "BatchItem"]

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
    """Why a sweep could not write the store folder ``path`` ('' if it can); leaves nothing behind.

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
    return _probe(probe)


def _probe(d: Path) -> str:
    """Why no folder can be made in ``d`` ('' if one can): made and removed at once, as the permission bits do
    not say it (root passes them everywhere, and /proc or /sys refuse whatever the bits say)."""
    import tempfile

    try:
        os.rmdir(tempfile.mkdtemp(prefix=".fpirhc-probe-", dir=d))
    except OSError as e:
        return f"cannot create folders in {d} ({type(e).__name__}: {e.strerror or e})"
    return ""


def _read_only_fs(d: Path) -> bool:
    try:
        return bool(os.statvfs(d).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def _now() -> pd.Timestamp:
    return pd.Timestamp(_dt.datetime.now(_dt.timezone.utc))


class Store:
    """A result store folder (see the module docstring for the layout and the rules)."""

    def __init__(self, path=None):
        self.path = resolve_store(path)
        self._catalog: Optional[Catalog] = None

    def __repr__(self):
        return f"Store({str(self.path)!r})"

    # ---------------------------------------------------------------- paths
    def file(self, dataset: str, rid: str) -> Path:
        """The file of a first-layout run (or of a batch, given its name): ``<dataset>/<rid>.parquet``."""
        if dataset not in DATASETS:
            raise ValueError(f"dataset={dataset!r} unknown; allowed: {', '.join(DATASETS)}")
        return self.path / dataset / f"{rid}.parquet"

    def data_file(self, dataset: str, rid: str) -> Optional[Path]:
        """The file holding ``dataset`` of run ``rid``'s newest committed row (None: no such run)."""
        row = self.catalog().get(rid)
        return None if row is None else data_path(self.path, dataset, row)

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

    @contextlib.contextmanager
    def lock_many(self, rids, force: bool = False):
        """Hold the locks of many runs at once (one holder file, fsynced once); yields ``{rid: why}`` of the
        runs whose lock another live job holds (those are not held)."""
        with _hold_many({rid: self._lockfile(rid) for rid in rids}, force=force) as refused:
            yield refused

    def write(self, rid: str, row: dict, steps=None, horizons=None) -> str:
        """Commit one run as a batch of its own (:meth:`write_batch`); returns the batch name."""
        return self.write_batch([BatchItem(rid, row, steps, horizons)])

    def write_batch(self, items) -> str:
        """Commit :class:`~fpirhc.runs.batch.BatchItem` s as one batch (data files first, the runs file last).

        Call it while holding the runs' locks. Each row gets ``run_id``, ``batch`` and the checksums of the
        data files written (``<ds>_sha256`` / ``<ds>_bytes``).
        """
        delay = float(os.environ.get(WRITE_DELAY_ENV, "0") or 0)
        name = _write_batch(self.path, items, delay)
        if self._catalog is not None:
            self._catalog.refresh()
        return name

    # ---------------------------------------------------------------- the cached decision
    def catalog(self, max_age: float = 0.0) -> Catalog:
        """The newest row of every run (:class:`~fpirhc.runs.catalog.Catalog`), refreshed on each call (with
        ``max_age``: unless it was less than that many seconds ago)."""
        if self._catalog is None:
            self._catalog = Catalog.of(self.path)
        return self._catalog.refresh(max_age=max_age)

    def run_row(self, rid: str) -> Optional[dict]:
        """The newest runs row of ``rid`` as a dict (all its columns), or None if the run is not committed."""
        row = self.catalog().get(rid)
        if row is None:
            return None
        t, _ = _tables.read_file(self.path / "runs" / f"{row['_file']}.parquet", stacklevel=3)
        if t is None:
            return None
        t = t.filter(pc.equal(t.column("run_id"), rid))
        return t.slice(t.num_rows - 1).to_pandas().iloc[0].to_dict() if t.num_rows else None

    def damage(self, rid: str, row: dict) -> str:
        """Why the steps/horizons files of a committed run are not the ones written ('' if they verify).

        Each file is checked against the checksum and size in its runs row (a row written before checksums
        were recorded: the file is decoded instead). A failed run has no files to check.
        """
        return Catalog(self.path).damage({"run_id": rid, **row}) if self._catalog is None else \
            self._catalog.damage({"run_id": rid, **row})

    def check(self, rid: str, code: Optional[str] = None, record: str = "full",
              record_every: int = 1, max_age: float = 0.0) -> tuple[bool, str]:
        """``(complete, why not)``: complete = a committed ``ok`` row (computed by ``code`` if given, recorded
        at least at ``record`` / ``record_every``) whose files verify. ``why not`` is '' for a run never committed.
        ``max_age``: the store's runs files are listed again only if the last listing is older (a sweep's
        cached decisions, taken in bulk; a job re-checks with the listing it made after taking its locks).
        """
        row = self.catalog(max_age).rows.get(rid)
        if row is None:
            return False, ""
        why = self._catalog.damage(row)
        if why:
            return False, why
        if row.get("status") != "ok":
            return False, f"previous result {row.get('status')}"
        if code is not None and row.get("code") != code:
            return False, "computed by other simulation code"
        if not covers(row, record, record_every):
            return False, (f"stored with record={row.get('record')} record_every={row.get('record_every')}, "
                           f"asked for record={record} record_every={record_every}")
        return True, ""

    def is_complete(self, rid: str, code: Optional[str] = None, record: str = "full", record_every: int = 1,
                    max_age: float = 0.0) -> bool:
        """True if ``rid`` has a committed ``ok`` runs row and data files that verify (see :meth:`check`)."""
        return self.check(rid, code, record, record_every, max_age)[0]

    # ---------------------------------------------------------------- reading
    def runs(self, where: Optional[dict] = None, **filters) -> pd.DataFrame:
        """All committed runs, one row each (the newest), filtered by column values.

        ``filters``: ``column=value`` or ``column=[values]`` (one of); ``where``: the same for dotted
        column names, e.g. ``{"optimizer.iterations": 21, "cost.alpha_c": [6, 8]}``. List-valued config
        columns (``plant.m``, ``q0_offset``, ...) hold tuples.
        """
        return self._runs(where, filters, with_file=False)

    def _runs(self, where, filters, with_file: bool, tables: Optional[list] = None) -> pd.DataFrame:
        """The runs frame; ``tables``: filled with the Arrow tables it was made from (after the push-down)."""
        filters = {**(where or {}), **filters}
        table, left = read_runs_table(self.path, with_file=with_file)
        if table is not None and filters:
            names = set(table.column_names).union(*(t.column_names for t in left))
            _filters.check_columns(names, filters, empty=False)
            table = _filters.push_down(table, filters)
        if tables is not None:
            tables.extend(t for t in [table, *left] if t is not None)
        out = _filters.filter_frame(_tables.runs_frame(table, left, sort=True), filters)
        return out.reset_index(drop=True)

    def _dataset(self, dataset: str, run_ids, where, filters) -> pd.DataFrame:
        read: list = []
        sel = self._runs(where, filters, with_file=True, tables=read)
        if run_ids is not None:
            want = list(dict.fromkeys(_as_list(run_ids)))
            pos = {r: i for i, r in enumerate(want)}
            sel = sel[sel["run_id"].isin(pos)]
            sel = sel.iloc[sorted(range(len(sel)), key=lambda i: pos[sel["run_id"].iloc[i]])]
        by_file: dict = {}
        checks, own = {}, {}  # the slices' checksums as ints, from the very rows selected (pandas may hold floats)
        for t in read:
            if f"{dataset}_check" in t.column_names and "_file" in t.column_names:
                for rid, f, c in zip(*(t.column(k).to_pylist() for k in ("run_id", "_file", f"{dataset}_check"))):
                    if isinstance(c, int):
                        own[(rid, f)] = c
        for row in sel.to_dict("records"):
            if row.get("status") == "failed":
                continue  # a failed run has no tables
            batch = row.get("batch")
            sha = row.get(f"{dataset}_sha256")
            if isinstance(batch, str) and batch and not (isinstance(sha, str) and sha):
                continue  # not recorded at this run's level (null: None, or NaN where pandas made the column float)
            p = data_path(self.path, dataset, row)
            if not p.exists():
                warnings.warn(f"fpirhc.store: run {row['run_id']} has no {dataset} file ({p})", stacklevel=3)
                continue
            by_file.setdefault(p, []).append(row["run_id"])
            if (row["run_id"], row.get("_file")) in own:
                checks[row["run_id"]] = own[(row["run_id"], row.get("_file"))]
        out = _tables.read_runs_data(by_file, stacklevel=4, order=sel["run_id"].tolist(), checks=checks)
        if out is None:
            return pd.DataFrame({"run_id": pd.Series(dtype="str")})
        return out[["run_id"] + [c for c in out.columns if c != "run_id"]]

    def steps(self, run_ids=None, where: Optional[dict] = None, **filters) -> pd.DataFrame:
        """Per-step tables of the selected committed runs (``run_ids`` and/or runs-column filters)."""
        return self._dataset("steps", run_ids, where, filters)

    def horizons(self, run_ids=None, where: Optional[dict] = None, **filters) -> pd.DataFrame:
        """Per-horizon tables (list cells ``F_opt``, ``lambda_opt``, ``eigenvalues`` come back as ndarrays)."""
        return self._dataset("horizons", run_ids, where, filters)

    def unreadable(self, runs: pd.DataFrame, datasets=("steps", "horizons")) -> dict:
        """``{run id: why}`` of the runs of ``runs`` whose stored row or tables are not the ones written.

        Each run's runs row is checked against its own checksum, and each data file against the SHA-256 and
        size its row records (hashed once per file), or, for a row written before checksums, read in full with
        every page's CRC checked; a file that fails makes every run it holds unreadable. Failed runs have no
        tables, and a table a run's record level did not keep is not asked for.
        """
        out = {}
        if not len(runs) or "run_id" not in runs.columns:
            return out
        cat = self.catalog()
        for rid in runs["run_id"]:
            row = cat.rows.get(rid)
            if row is None:
                continue  # not committed (any more): nothing stored to read
            why = cat.damage(row, datasets)
            if why:
                out[rid] = why
        return out

    def lost_rows(self) -> list:
        """``[(row or None, why)]`` of the runs whose runs file cannot be read, so that no reader of the runs
        table leaves them out unsaid: each row as the runs index last saw it (None: the index never had it)."""
        from .index import indexed_rows

        cat = self.catalog()
        out = []
        for stem, why in sorted(cat.lost.items()):
            known = indexed_rows(self.path, stem)
            out.extend((r, f"runs file {stem}.parquet unreadable ({why})") for r in known
                       if r.get("run_id") not in cat.rows)  # else a newer row of the run is readable
            if not known:
                out.append((None, f"runs file {stem}.parquet unreadable ({why}); its runs are unknown"))
        return out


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
