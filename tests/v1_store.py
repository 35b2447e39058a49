"""A store of the first layout (one file per run and dataset, ``runs/<run_id>.parquet`` the commit marker), written
as fpirhc wrote it before batches: the readers must keep reading such stores (issue 22)."""
from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq

from fpirhc.runs import tables as _tables


def write_v1(store, rid: str, row: dict, steps=None, horizons=None, checksums: bool = True):
    """Write one run as the first layout did: steps, horizons, then the runs row (with their checksums)."""
    store = Path(store)
    sums = {}
    for ds, df in (("steps", steps), ("horizons", horizons)):
        if df is None:
            continue
        path = store / ds / f"{rid}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(_tables.data_table(df, rid), path)
        if checksums:
            import hashlib
            data = path.read_bytes()
            sums.update({f"{ds}_sha256": hashlib.sha256(data).hexdigest(), f"{ds}_bytes": len(data)})
    (store / "runs").mkdir(parents=True, exist_ok=True)
    pq.write_table(_tables.row_table({**row, **sums, "run_id": rid}), store / "runs" / f"{rid}.parquet")
