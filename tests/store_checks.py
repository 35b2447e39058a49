"""Shared by the store tests at study size (test_study_size, test_driver_memory): a small synthetic run result, a
process without a shared catalog, and an independent reference for the newest committed row of each run."""
from __future__ import annotations

import pyarrow.parquet as pq
import pytest

from fpirhc.bench.store_bench import _base_result
from fpirhc.runs import catalog as cat
from fpirhc.runs import index as ix


@pytest.fixture(scope="module")
def base():
    return _base_result(20)


@pytest.fixture()
def fresh(monkeypatch):
    """No catalog shared with the other tests of this process."""
    monkeypatch.setattr(cat, "_SHARED", {})


def reference_rows(path) -> dict:
    """Independent reference: every runs file read with pyarrow, the last committed row of each run id."""
    files = sorted((path / "runs").glob("[!.]*.parquet"), key=lambda p: ix.commit_key(p.stem))
    out = {}
    for p in files:
        for row in pq.read_table(p).to_pylist():
            out[row["run_id"]] = {**row, "_file": p.stem}
    return out
