"""Batched commits to the store: many runs in one set of files, committed at once (:func:`write_batch`).

A batch named ``b<UTC time>-<host hash>-<pid>-<seq>`` is three files::

    steps/<batch>.parquet      the steps of every run of the batch that recorded steps, one row group a run
    horizons/<batch>.parquet   the same for horizons
    runs/<batch>.parquet       one row per run (the commit marker, written last)

Each file is encoded in memory, written under a hidden temp name, fsynced and :func:`os.replace`-d into place;
the runs file goes last, and then the runs folder is fsynced, so a batch is committed whole or not at all.
A writer killed before the runs file's rename leaves at most data files that no runs row names, which
``python -m fpirhc.store verify`` reports as orphans and ``--repair`` removes; the batch's runs are simply
not in the store, and a rerun computes them. Every row of a batch records the name of its batch (column
``batch``) and the SHA-256 and size of the batch's steps and horizons files, so a damaged file marks exactly
the runs it holds as damaged; and checksums of its own values (``row_check``) and of its run's slice of each
data file (``steps_check``, ``horizons_check``; :mod:`fpirhc.runs.checksums`). Pages carry CRC checksums (``write_page_checksum``), checked on every read.

A run id may be committed more than once (a recompute, ``force=true``, two sweeps racing): the row committed
last wins (:func:`fpirhc.runs.index.latest_rows`: by batch name, which begins with the commit time), so a recompute replaces a result atomically, and the old files
stay readable until the new ones are committed; compaction deletes files all of whose rows are superseded.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import itertools
import os
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import pyarrow as pa

from .checksums import ROW_CHECK, row_checks, slice_checks
from .tables import batch_table, data_table, rows_table, write_tables

__all__ = ["BatchItem", "new_batch_name", "write_batch", "is_batch_name", "BATCH_PREFIX", "clean_dead_temps", "dead_temp"]

BATCH_PREFIX = "b"
_SEQ = itertools.count()
_HOST = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:6]


@dataclass
class BatchItem:
    """One run to commit: its id, its runs row, and its tables (None: not recorded)."""

    run_id: str
    row: dict
    steps: object = None
    horizons: object = None


def new_batch_name() -> str:
    """A unique, time-sortable batch name (``b20261220T154612123456-1a2b3c-4806-000000``): it sorts in commit
    order (on one clock), which is how readers choose among rows of the same run id."""
    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%S%f")
    return f"{BATCH_PREFIX}{now}-{_HOST}-{os.getpid()}-{next(_SEQ):06d}"


def is_batch_name(stem: str) -> bool:
    """True for a batch file's stem (a run id, the stem of a file of the first layout, is 16 hex digits)."""
    return stem.startswith(BATCH_PREFIX) and "-" in stem


def _fsync_dir(d: Path):
    with contextlib.suppress(OSError):
        fd = os.open(d, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _as_table(data, rid: str) -> Optional[pa.Table]:
    if data is None:
        return None
    if isinstance(data, pa.Table):
        if "run_id" in data.column_names:
            data = data.drop_columns(["run_id"])
        return data.add_column(0, "run_id", pa.array([rid] * data.num_rows, pa.string()))
    return data_table(data, rid)


def write_batch(store, items: Sequence[BatchItem], delay: float = 0.0, name: Optional[str] = None) -> str:
    """Commit ``items`` as one batch of ``store`` (see the module docstring); returns the batch name.

    The rows are completed here with ``run_id``, ``batch`` and the data files' ``<ds>_sha256`` /
    ``<ds>_bytes`` (None for a run that recorded no such table). ``delay`` (test-only) pauses in the middle
    of writing each data file, to kill a writer mid-batch.
    """
    store = Path(store)
    name = name or new_batch_name()
    seen: dict = {}
    for it in items:  # one row per run id in a batch: the last one given wins
        seen[it.run_id] = it
    items = list(seen.values())
    sums: dict = {it.run_id: {} for it in items}
    written = []
    try:
        for ds in ("steps", "horizons"):
            given = [(it.run_id, getattr(it, ds)) for it in items if getattr(it, ds) is not None]
            if not given:
                continue
            dest = store / ds / f"{name}.parquet"
            if all(isinstance(v, dict) for _, v in given):  # columns of arrays: one table, built column by column
                table, own = batch_table(given)
                checks = slice_checks(table)
                sha, size = write_tables([table], dest, delay, own=own)
                parts = given
            else:
                parts = [(rid, _as_table(v, rid)) for rid, v in given]
                checks = {rid: slice_checks(t).get(rid, 0) for rid, t in parts}
                sha, size = write_tables([t for _, t in parts], dest, delay)
            written.append(dest)
            for rid, _ in parts:
                sums[rid].update({f"{ds}_sha256": sha, f"{ds}_bytes": size, f"{ds}_check": checks.get(rid, 0)})
        rows = []
        for it in items:
            row = {k: v for k, v in it.row.items() if k != ROW_CHECK}
            row.update({"run_id": it.run_id, "batch": name, "steps_sha256": None, "steps_bytes": None,
                        "steps_check": None, "horizons_sha256": None, "horizons_bytes": None, "horizons_check": None})
            row.update(sums[it.run_id])
            rows.append(row)
        table = rows_table(rows)
        table = table.append_column(ROW_CHECK, pa.array(row_checks(table).view("int64"), pa.int64()))
        write_tables([table], store / "runs" / f"{name}.parquet")
    except BaseException:
        for p in written:  # not committed: its data files would only be orphans
            with contextlib.suppress(OSError):
                p.unlink()
        raise
    _fsync_dir(store / "runs")
    return name


def _temp_owner(name: str) -> tuple:
    """``(host hash or None, pid)`` of a hidden temp file ``.<final name>.<pid>.tmp`` (None, None: not one)."""
    if not (name.startswith(".") and name.endswith(".tmp")):
        return None, None
    parts = name[1:-4].rsplit(".", 1)
    if len(parts) != 2 or not parts[1].isdigit():
        return None, None
    pid, final = int(parts[1]), parts[0]
    bits = final.split("-")
    host = bits[1] if final.startswith(BATCH_PREFIX) and len(bits) >= 4 else \
        bits[2] if final.startswith("seg-") and len(bits) >= 5 else None
    return host, pid


def dead_temp(name: str) -> bool:
    """True if ``name`` is a hidden temp file of a writer on this host whose pid is gone."""
    from .locks import pid_alive

    host, pid = _temp_owner(name)
    return pid is not None and (host is None or host == _HOST) and not pid_alive(pid)


def clean_dead_temps(store) -> int:
    """Delete the hidden temp files that writers on this host left when they died (their pid is gone);
    returns how many. A live writer's, or another host's, are left alone."""
    from .locks import pid_alive

    n = 0
    for ds in ("runs", "steps", "horizons", "index"):
        d = Path(store) / ds
        if not d.is_dir():
            continue
        for p in d.iterdir():
            host, pid = _temp_owner(p.name)
            if pid is None or (host is not None and host != _HOST) or pid_alive(pid):
                continue
            with contextlib.suppress(OSError):
                p.unlink()
                n += 1
    return n
