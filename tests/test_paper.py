"""python -m fpirhc.paper end to end (sweep subprocesses into a temporary store), the claims' dependence on
the stored numbers, and the summary CLI on the store the sweeps wrote."""
from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from fpirhc.results import analysis as A
from fpirhc.results import paper as P
from fpirhc.runs.store import Store

pytestmark = pytest.mark.slow

T = 0.1  # simulated seconds per run: enough horizons (25) for every figure and metric, seconds per job
ENV = {**os.environ, "MPLBACKEND": "Agg"}
TABLES = ("table1.md", "results.md", "results.csv", "claims.md", "comparison.md")
FILES = tuple(f"fig{i}.png" for i in range(2, 11)) + TABLES


def _paper(*args, cwd):
    return subprocess.run([sys.executable, "-m", "fpirhc.paper", *args], capture_output=True, text=True,
                          env=ENV, cwd=cwd, timeout=900)


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("paper")
    store, out1, out2 = root / "store", root / "out1", root / "out2"
    first = _paper("--store", str(store), "--out", str(out1), "--T", str(T), cwd=root)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    second = _paper("--store", str(store), "--out", str(out2), "--T", str(T), cwd=root)
    assert second.returncode == 0, second.stderr[-3000:]
    return root, store, out1, out2, first, second


def test_paper_writes_every_file(paper_run):
    root, store, out1, *_ = paper_run
    for name in FILES:
        p = out1 / name
        assert p.is_file() and p.stat().st_size > 0, name
    for i in range(2, 11):
        assert (out1 / f"fig{i}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    results = pd.read_csv(out1 / "results.csv")
    assert list(results["scenario"]) == list(P.PAPER_SCENARIOS)
    assert set(results["status"]) <= {"ok", "diverged"}
    assert "wall_time" not in results.columns
    # each row is the stored run of that scenario at T
    runs = Store(store).runs()
    for r in results.itertuples(index=False):
        row = runs[runs["run_id"] == r.run_id].iloc[0]
        assert row["scenario"] == r.scenario and float(row["T"]) == pytest.approx(T)
        assert r.rms_error == pytest.approx(float(row["rms_error"]), rel=1e-9, abs=1e-12)
    # the extra runs the claims need are in the store
    for s, ov in A.EXTRA_RUNS:
        assert A.select_run(runs, s, T, **ov) is not None, (s, ov)
    md = (out1 / "results.md").read_text()
    rules = md.split("## The step rules on fig5 and fig9", 1)[1]
    for s, rule in P.RULE_RUNS:
        assert f"| {s} | {rule} |" in rules
    assert "missing" not in rules
    table1 = (out1 / "table1.md").read_text()
    assert "| L10 | m | -5 | -6.5 | 1.3 | 5 | 1.3 |" in table1
    assert "| k12 | N m^-sigma | 16 | 17.6 | 1.1 | 16 | 1.1 |" in table1


def test_second_run_reuses_the_store_and_gives_identical_tables(paper_run):
    root, store, out1, out2, first, second = paper_run
    assert "cached" in second.stdout + second.stderr
    for name in TABLES:
        assert (out1 / name).read_text() == (out2 / name).read_text(), name


def test_figures_carry_version_and_run_ids(paper_run):
    root, store, out1, *_ = paper_run
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = Store(store).runs()
    fr = A.load(store)
    fig9 = A.select_run(runs, "fig9", T)
    fig = A.plot_figure("fig10", fr, {"fig9": fig9["run_id"]})
    try:
        footer = [t.get_text() for t in fig.texts]
        assert any(fig9["run_id"] in t and "fpirhc " in t for t in footer)
    finally:
        plt.close(fig)


def _set_metric(store: Path, rid: str, keep_check: bool = True, **values):
    """Edit run ``rid``'s row in its runs file (a batch may hold other runs' rows too); with ``keep_check``
    its row checksum is recomputed (a stored result that says something else), else it is left as written
    (a damaged row)."""
    import pyarrow.compute as pc

    from fpirhc.runs.checksums import ROW_CHECK, row_checks
    from fpirhc.runs.store import Store

    path = store / "runs" / f"{Store(store).catalog().rows[rid]['_file']}.parquet"
    table = pq.read_table(path)
    mine = pc.equal(table.column("run_id"), rid)
    for k, v in values.items():
        i = table.schema.get_field_index(k)
        typ = table.schema.field(k).type
        table = table.set_column(i, k, pc.if_else(mine, pa.scalar(v, typ), table.column(k)))
    if keep_check:
        i = table.schema.get_field_index(ROW_CHECK)
        table = table.set_column(i, ROW_CHECK, pa.array(row_checks(table).view("int64"), pa.int64()))
    pq.write_table(table, path)


def _verdict(claims_md: str, claim: str) -> str:
    for line in claims_md.splitlines():
        if line.startswith(f"| {claim.replace('|', chr(92) + '|')} |"):
            return line.rstrip(" |").rsplit("| ", 1)[-1].strip()
    raise AssertionError(f"claim {claim!r} not in claims.md")


def test_claims_verdicts_come_from_the_store(paper_run, tmp_path):
    root, store, out1, *_ = paper_run
    claim = "adaptivity improves tracking under model error"
    md = (out1 / "claims.md").read_text()
    runs = Store(store).runs()
    a5, n5 = A.select_run(runs, "fig5", T), A.select_run(runs, "fig5_nonadaptive", T)
    before = _verdict(md, claim)
    expect = A.SUPPORTED if a5["rms_error"] < A.ADAPTIVE_GAIN_MIN * n5["rms_error"] else A.CONTRADICTED
    assert before == expect
    # rewrite the stored fig5 rms error so that the verdict must flip, regenerate from the store only
    new = (0.5 if before == A.CONTRADICTED else 2.0) * float(n5["rms_error"])
    copy = tmp_path / "store"
    import shutil

    shutil.copytree(store, copy)
    _set_metric(copy, a5["run_id"], rms_error=new)
    res = _paper("--store", str(copy), "--out", str(tmp_path / "out"), "--T", str(T), "--no-run", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    after = _verdict((tmp_path / "out" / "claims.md").read_text(), claim)
    assert after != before and after in (A.SUPPORTED, A.CONTRADICTED)
    assert f"adaptive {A._fmt(new)} m" in (tmp_path / "out" / "claims.md").read_text()
    # the PID claim: mark the PID-from-start run as diverged and the verdict becomes supported
    pid = A.select_run(runs, "fig9", T, **{"tracking.t_switch": 0.0})
    _set_metric(copy, pid["run_id"], status="diverged")
    res = _paper("--store", str(copy), "--out", str(tmp_path / "out"), "--T", str(T), "--no-run", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    pd_pid = A.select_run(runs, "fig9", T)
    want = A.SUPPORTED if pd_pid["status"] == "ok" else A.CONTRADICTED
    if float(pd_pid["tracking.t_switch"]) >= float(pd_pid["t_end"]):
        want = A.NOT_MEASURABLE  # issue 28: at T = 0.1 the preset never reaches its PID switch (t_switch = 1 s)
    assert _verdict((tmp_path / "out" / "claims.md").read_text(),
                    "PID from the start diverges, PD then PID does not") == want


def test_a_damaged_row_feeds_no_claim_and_is_named(paper_run, tmp_path):
    """Issue 28: a runs row changed after it was written (its checksum no longer matches its values) is left out
    of the paper, which names it; the claim only it could measure is "not measurable". Before, the changed
    number decided the verdict (the paper did not check its runs as the summary does)."""
    import shutil

    root, store, out1, *_ = paper_run
    claim = "adaptivity improves tracking under model error"
    runs = Store(store).runs()
    a5, n5 = A.select_run(runs, "fig5", T), A.select_run(runs, "fig5_nonadaptive", T)
    before = _verdict((out1 / "claims.md").read_text(), claim)
    assert before in (A.SUPPORTED, A.CONTRADICTED)
    copy = tmp_path / "store"
    shutil.copytree(store, copy)
    _set_metric(copy, a5["run_id"], keep_check=False,
                rms_error=(0.5 if before == A.CONTRADICTED else 2.0) * float(n5["rms_error"]))
    res = _paper("--store", str(copy), "--out", str(tmp_path / "out"), "--T", str(T), "--no-run", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "left out 1 damaged run(s)" in res.stdout and a5["run_id"] in res.stdout, res.stdout
    assert _verdict((tmp_path / "out" / "claims.md").read_text(), claim) == A.NOT_MEASURABLE
    results = pd.read_csv(tmp_path / "out" / "results.csv")
    assert a5["run_id"] not in set(results["run_id"].dropna())


def test_summary_cli_on_the_swept_store(paper_run):
    root, store, *_ = paper_run
    out = subprocess.run([sys.executable, "-m", "fpirhc.analysis", "summary", "--store", str(store),
                          "--by", "scenario,horizon", "--metrics", "rms_error,delay_q1", "--format", "csv"],
                         capture_output=True, text=True, env=ENV, timeout=120)
    assert out.returncode == 0, out.stderr
    t = pd.read_csv(io.StringIO(out.stdout))
    runs = Store(store).runs()
    assert t["n_runs"].sum() == len(runs)
    g = t.set_index(["scenario", "horizon"])
    for n in (6, 10, 20):
        sel = runs[(runs["scenario"] == "fig4") & (runs["horizon"] == n)]
        assert g.loc[("fig4", n), "rms_error"] == pytest.approx(sel["rms_error"].mean(), rel=1e-9)
    text = subprocess.run([sys.executable, "-m", "fpirhc.analysis", "summary", "--store", str(store)],
                          capture_output=True, text=True, env=ENV, timeout=120)
    assert text.returncode == 0 and "fig4_untamed" in text.stdout and "rms_error" in text.stdout


def test_reproduction_section_is_regenerated(paper_run, tmp_path):
    root, store, out1, *_ = paper_run
    doc = tmp_path / "R.md"
    doc.write_text(f"# title\n\nprose\n\n{P.BEGIN}\nold numbers\n{P.END}\n\nmore prose\n")
    P.update_reproduction(doc, out1)
    text = doc.read_text()
    assert "old numbers" not in text and text.startswith("# title\n\nprose\n") and text.endswith("more prose\n")
    assert "### Claims of the paper, checked" in text and "### Results: one row per paper scenario" in text
    P.update_reproduction(doc, out1)
    assert doc.read_text() == text


def test_horizon_study_counts_runs_of_other_code_as_missing(paper_run):
    """The study runs what is missing before it reads the store; a run stored by other code (its ``code``
    column not this code's fingerprint) must count as missing, so it is computed again and not read."""
    import importlib.util

    import numpy as np

    from fpirhc.runs.store import code_fingerprint

    root, store, *_ = paper_run
    path = Path(__file__).resolve().parent.parent / "analysis" / "horizon_study.py"
    spec = importlib.util.spec_from_file_location("horizon_study", path)
    hs = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hs)
    runs = Store(store).runs()
    assert (runs["code"] == code_fingerprint()).all()
    assert hs.missing_runs(hs.current(runs), ["fig4", "fig9"], [6, 10, 20], T) == []
    row = A.select_run(runs, "fig9", T, horizon=10)
    stale = runs.assign(code=np.where(runs["run_id"] == row["run_id"], "0123456789abcdef", runs["code"]))
    assert hs.missing_runs(hs.current(stale), ["fig4", "fig9"], [6, 10, 20], T) == [("fig9", 10)]
    assert hs.missing_runs(stale, ["fig4", "fig9"], [6, 10, 20], T) == []  # what the study used to look at


def test_horizon_study_script(paper_run, tmp_path):
    root, store, *_ = paper_run
    script = Path(__file__).resolve().parent.parent / "analysis" / "horizon_study.py"
    res = subprocess.run([sys.executable, str(script), "--store", str(store), "--out", str(tmp_path / "hs"),
                          "--T", str(T), "--no-run"], capture_output=True, text=True, env=ENV, timeout=300)
    assert res.returncode == 0, res.stderr
    t = pd.read_csv(tmp_path / "hs" / "horizon_study.csv")
    assert sorted(set(t["horizon"])) == [6, 10, 20] and set(t["scenario"]) == {"fig4", "fig9"}
    runs = Store(store).runs()
    for r in t.itertuples(index=False):
        row = A.select_run(runs, r.scenario, T, horizon=int(r.horizon))
        assert r.run_id == row["run_id"] and r.rms_error == pytest.approx(float(row["rms_error"]))
    assert (tmp_path / "hs" / "horizon_study.png").stat().st_size > 0
    assert "## Answer" in (tmp_path / "hs" / "horizon_study.md").read_text()
