"""What a store holds, in memory: the newest runs row of every run id, kept up to date cheaply (:class:`Catalog`).

A sweep asks of each of its jobs whether the store already has it (the cached decision) and, for the jobs it
computes, how long they took last time. Reading the runs table once (:func:`fpirhc.runs.index.read_runs_table`:
the index segments plus the runs files they do not cover) costs a fraction of a second for 100,000 runs; a row
becomes a dict of the few columns those questions need only when it is asked for (:class:`_Rows`). Each later
:meth:`Catalog.refresh` lists ``runs/`` and ``index/`` and reads only the files that appeared since (a concurrent
sweep's batches), or everything again if a file changed or vanished. A process has one catalog per store
(:meth:`Catalog.of`), shared by all its :class:`~fpirhc.runs.store.Store` objects of that folder.

The data files a row names are verified against the SHA-256 recorded in the row (:meth:`Catalog.damage`),
each file hashed once per process while its size, modification time and inode stay the same, the next batches'
files hashed ahead on a background thread (:mod:`fpirhc.runs.hashing`); every row read is
checked against its own checksum (``row_check``, :mod:`fpirhc.runs.checksums`), so a damaged row is never
``cached``.
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import pyarrow as pa

from . import hashing as _hashing
from .checksums import check_rows
from .index import _read_fresh, commit_key, latest_rows, read_runs_table, scan_runs, scan_segments
from .tables import check_file, combine

__all__ = ["Catalog", "KEY_COLUMNS", "data_path", "RECORD_LEVELS", "covers"]

KEY_COLUMNS = ("run_id", "status", "code", "batch", "steps_sha256", "steps_bytes", "steps_check", "horizons_sha256",
               "horizons_bytes", "horizons_check", "record", "record_every", "started", "finished", "_file")
"""The runs columns a catalog keeps per run."""
RECORD_LEVELS = ("summary", "horizons", "full")
"""What a run stores, least first: its runs row only; and its horizons table; and its steps table too."""

def data_path(store, dataset: str, row: dict) -> Path:
    """The file holding ``dataset`` (steps or horizons) of the run of ``row``: its batch's, or its own
    (a run of the first layout, one file per run)."""
    batch = row.get("batch")
    stem = batch if isinstance(batch, str) and batch else row["run_id"]
    return Path(store) / dataset / f"{stem}.parquet"


def _level(row: dict) -> tuple:
    rec = row.get("record")
    every = row.get("record_every")
    rec = rec if isinstance(rec, str) and rec in RECORD_LEVELS else "full"  # the first layout recorded all
    every = int(every) if isinstance(every, (int, float, np.integer)) and every == every and every >= 1 else 1
    return RECORD_LEVELS.index(rec), every


def covers(row: dict, record: str = "full", record_every: int = 1) -> bool:
    """True if the run of ``row`` stored at least what ``record`` / ``record_every`` asks for."""
    have, every = _level(row)
    want = RECORD_LEVELS.index(record)
    if have < want:
        return False
    return want < 2 or record_every % every == 0


class _Rows(Mapping):
    """``{run id: row}`` of a catalog: the rows of one runs table, made dicts of the :data:`KEY_COLUMNS` only when
    asked for, and the rows absorbed since (a sweep's new batches), which win over the table's.

    A store of 100,000 runs thus costs its table read and its run ids, not 100,000 dicts, for a job that asks
    about one run. The first rows asked for are made one at a time (each checked against its own ``row_check``:
    ~5 ms a row of 150 columns), :data:`ONE_BY_ONE` plus one per 1,000 rows of the table; after that every row
    is made and checked at once (a sweep's cached decisions, a verify of the whole store; ~0.1 s per 10,000
    rows), which is the cheaper way for many.
    """

    ONE_BY_ONE = 8

    def __init__(self, table: Optional[pa.Table] = None, whole: Optional[Callable] = None):
        self._keyed(table)
        self._whole = whole
        """None, or ``() -> (the whole table, leftovers)`` when ``table`` holds the key columns only: read (once) when the first
        row must be made (a row is checked against its checksum, which covers all its columns)."""
        self._made: dict = {}
        self._new: dict = {}
        self._n_new = 0  # absorbed run ids the table does not have

    def _keyed(self, table: Optional[pa.Table]):
        self._table = table if table is not None and table.num_rows else None
        ids = self._table.column("run_id").to_pylist() if self._table is not None else []
        self._pos = dict(zip(ids, range(len(ids))))  # read_runs_table gives one row per run id (latest_rows)

    def _read_whole(self):
        """The whole table in place of the key columns (read now: it is the store as it is now, so it replaces
        the key table, run ids and all, and the rows absorbed since, whose runs files it holds; no row was made
        from the key table)."""
        if self._whole is not None:
            whole, self._whole = self._whole, None
            table, left = whole()
            self._keyed(table)
            self._new, self._n_new = {}, 0
            for t in left:  # a runs file of an old layout written since the key read: absorbed, as in a refresh
                for row in _rows_of(t):
                    self.put(row)

    def __len__(self):
        return len(self._pos) + self._n_new

    def __iter__(self):
        yield from self._pos
        yield from (r for r in self._new if r not in self._pos)

    def __contains__(self, rid):
        return rid in self._new or rid in self._pos

    def __getitem__(self, rid):
        row = self._new.get(rid)
        if row is not None:
            if isinstance(row, tuple):  # absorbed packed (put_values): made a dict once asked for
                row = self._new[rid] = _row(row)
            return row
        row = self._made.get(rid)
        if row is not None:
            return row
        i = self._pos[rid]  # KeyError for a run the store does not have
        if self._whole is not None:
            self._read_whole()
            i = self._pos[rid]  # gone meanwhile: KeyError, as for a run never stored
        if len(self._made) < self.ONE_BY_ONE + len(self._pos) // 1000:
            row = _rows_of(self._table.slice(i, 1))[0]
        else:
            self._make_all()
            row = self._made[rid]
        self._made[rid] = row
        return row

    def _make_all(self):
        self._read_whole()
        if self._table is not None and len(self._made) < len(self._pos):
            self._made = dict(zip(self._pos, _rows_of(self._table)))

    def put(self, row: dict):
        """Absorb ``row`` (a newer commit of its run wins; an older one is ignored)."""
        self._keep(row["run_id"], row.get("_file") or "", row)

    def put_values(self, vals: tuple, damaged: bool = False):
        """:meth:`put` of the row of :data:`KEY_COLUMNS` values ``vals``, kept as that tuple until it is asked for
        (a sweep's driver absorbs every run it computes: a test store's row held 1,329 bytes as a dict, 449 so)."""
        self._keep(vals[0], vals[_FILE_AT] or "", _row(vals, True) if damaged else vals)

    def _keep(self, rid: str, file: str, held):
        """Hold ``held`` (a row, or its packed values) as ``rid``'s row committed in runs file ``file``, unless the
        row held already was committed later."""
        old = self._file_of(rid)
        if old is None or commit_key(file) > commit_key(old):
            if rid not in self._new and rid not in self._pos:
                self._n_new += 1
            self._new[rid] = held

    def _file_of(self, rid: str) -> Optional[str]:
        """The runs file of the newest row of ``rid`` held (None: none), without making the row (so without
        reading the whole table behind a key table: a concurrent sweep's batch is absorbed cheaply)."""
        for held in (self._new, self._made):
            if rid in held:
                row = held[rid]
                return (row[_FILE_AT] if isinstance(row, tuple) else row.get("_file")) or ""
        i = self._pos.get(rid)
        if i is None:
            return None
        return (self._table.column("_file")[i].as_py() or "") if "_file" in self._table.column_names else ""


def _rows_of(table: pa.Table) -> list:
    """The :data:`KEY_COLUMNS` of every row of a runs table as dicts, each row checked against its own checksum
    (the whole row, not only these columns): a damaged one carries ``_row_damage``."""
    return [_row(v, d) for v, d in zip(*_key_values(table))]


_FILE_AT = KEY_COLUMNS.index("_file")
_FEW = ("status", "code", "batch", "steps_sha256", "steps_bytes", "horizons_sha256", "horizons_bytes", "record",
        "record_every", "_file")
"""Key columns of a few values per batch (text or integers): one object per value, not one per row."""


def _key_values(table: pa.Table) -> tuple:
    """``(a tuple of the KEY_COLUMNS values per row, damaged per row)`` of a runs table (see :func:`_rows_of`)."""
    n = table.num_rows
    cols = []
    for c in KEY_COLUMNS:
        vals = table.column(c).to_pylist() if c in table.column_names else [None] * n
        kind = table.schema.field(c).type if c in _FEW and c in table.column_names else None
        if kind is not None and (pa.types.is_string(kind) or pa.types.is_integer(kind)):
            seen: dict = {}
            vals = [seen.setdefault(v, v) for v in vals]
        cols.append(vals)
    return list(zip(*cols)), check_rows(table)


def _row(vals: tuple, damaged: bool = False) -> dict:
    row = dict(zip(KEY_COLUMNS, vals))
    if damaged:
        row["_row_damage"] = "runs row damaged (its values do not match its checksum)"
    return row


_SHARED: dict = {}
"""{real path of a store: Catalog} of this process (:meth:`Catalog.of`)."""


class Catalog:
    """The newest runs row of each run id of a store (the :data:`KEY_COLUMNS`), refreshed incrementally."""

    def __init__(self, store):
        self.path = Path(store)
        self.rows: _Rows = _Rows()
        self.lost: dict = {}
        """``{runs file stem: why}`` of the runs files that could not be read (their runs are not in ``rows``)."""
        self._files: Optional[dict] = None
        self._segments: Optional[dict] = None
        self._at = 0.0
        self._batches: Optional[dict] = None
        """The sorted batches of the rows' table and each one's place (:meth:`_next_batches`), made once a table."""
        self._verified: set = set()
        """``(dataset, batch, sha256, bytes)`` of the batch files verified since the last listing: a batch's
        runs share its files, so a sweep's cached decisions hash and stat each file once, not once a run."""

    @classmethod
    def of(cls, store) -> "Catalog":
        """This process's one catalog of ``store`` (every :class:`~fpirhc.runs.store.Store` of the same folder
        shares it, so a sweep's driver, its in-process job and its checks read the runs table once)."""
        key = os.path.realpath(store)
        cat = _SHARED.get(key)
        if cat is None:
            cat = _SHARED[key] = cls(store)
        return cat

    def __len__(self):
        return len(self.rows)

    def get(self, rid: str, max_age: float = 0.0) -> Optional[dict]:
        self.refresh(max_age=max_age)
        return self.rows.get(rid)

    def _absorb(self, table):
        if table is None or not table.num_rows:
            return
        for vals, damaged in zip(*_key_values(table)):
            self.rows.put_values(vals, damaged)

    def refresh(self, force: bool = False, max_age: float = 0.0) -> "Catalog":
        """Bring the catalog up to date with the store's runs files (cheap when nothing changed); with
        ``max_age``, not if it was brought up to date less than that many seconds ago.

        New runs files are read alone; a runs file changed or gone, or an index segment written, changed or
        merged since (a compaction, or a damaged copy rewritten), makes it read the whole runs table again."""
        import time

        now = time.monotonic()
        if not force and max_age > 0 and self._files is not None and now - self._at < max_age:
            return self
        self._at = now
        self._verified = set()  # data files are verified again after every listing
        files, segs = scan_runs(self.path), scan_segments(self.path)
        if not force and self._files is not None and files == self._files and segs == self._segments:
            return self
        old = self._files
        if force or old is None or segs != self._segments or any(files.get(s) != ident for s, ident in old.items()):
            self.lost = {}
            table, left = read_runs_table(self.path, with_file=True, lost=self.lost, columns=KEY_COLUMNS)
            if left:  # tables that do not combine (old layouts): the whole table at once, as before
                self.lost = {}
                table, left = read_runs_table(self.path, with_file=True, lost=self.lost)
                self.rows = _Rows(table)
            else:
                self.rows = _Rows(table, whole=self._whole_table)
            for t in left:
                self._absorb(t)
        else:  # only new files: read them alone
            table, left = combine(_read_fresh(self.path, set(files) - set(old), self.lost))
            self._absorb(latest_rows(table))
            for t in left:
                self._absorb(t)
        self._files, self._segments = files, segs
        return self

    def damage(self, row: dict, datasets=("steps", "horizons")) -> str:
        """Why ``row`` or the data files of its run are not the ones written ('' if they verify).

        A row whose values do not match its ``row_check`` is damaged; a failed run has no files; a run that
        recorded no steps (or no horizons) has no such file to check.
        """
        if row.get("_row_damage"):
            return row["_row_damage"]
        if row.get("status") == "failed":
            return ""
        for ds in datasets:
            sha, size = row.get(f"{ds}_sha256"), row.get(f"{ds}_bytes")
            if isinstance(row.get("batch"), str) and row.get("batch"):
                if not sha:
                    continue  # not recorded at this run's level
                key = (ds, row["batch"], sha, size)
                if key in self._verified:
                    continue  # this batch file verified since the last listing (the other runs of its batch)
                path = data_path(self.path, ds, row)
                if not path.exists():
                    return f"{ds} file missing"
                _hashing.ahead(self._next_batches(row["batch"]))
                if size is not None and os.path.getsize(path) != int(size):
                    n = os.path.getsize(path)
                    return f"{ds} file {'truncated' if n < int(size) else 'damaged'} ({n} of {int(size)} bytes)"
                if _hashing.sha(path) != sha:
                    return f"{ds} file damaged (checksum)"
                self._verified.add(key)
                continue
            path = data_path(self.path, ds, row)
            why = check_file(path, sha, size)  # a first-layout run: its own files
            if why:
                return f"{ds} file {why}"
        return ""


    def _whole_table(self) -> tuple:
        """Every run's newest row, all columns, and the leftovers (:class:`_Rows` asks when it first makes a row)."""
        return read_runs_table(self.path, with_file=True, lost=self.lost)

    AHEAD = 8
    """Batches whose data files are hashed ahead of a cached decision (:mod:`fpirhc.runs.hashing`)."""

    def _next_batches(self, batch: str) -> list:
        """The data files of the :data:`AHEAD` batches after ``batch`` in the table's order of commits (a
        sweep's cached decisions ask for its batches about in that order)."""
        t = self.rows._table
        if self._batches is None or self._batches["table"] is not t:  # made once per table read
            names = sorted(set(t.column("batch").drop_null().to_pylist()) - {""}) \
                if t is not None and "batch" in t.column_names else []
            self._batches = {"table": t, "order": names, "at": {b: i for i, b in enumerate(names)}}
        i = self._batches["at"].get(batch)
        if i is None:
            return []
        after = self._batches["order"][i + 1:i + 1 + self.AHEAD]
        root = str(self.path)
        return [os.path.join(root, ds, b + ".parquet") for b in after for ds in ("steps", "horizons")]
