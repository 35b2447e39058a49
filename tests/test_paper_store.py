"""python -m fpirhc.paper keeps its runs in a store of its own inside --out unless --store names one (issue 13):
the paper's runs are never mixed into ./results or $FPIRHC_STORE by default."""
from __future__ import annotations

from pathlib import Path

import pytest

from fpirhc.results import paper as P


@pytest.fixture
def sweeps(monkeypatch):
    """run_sweeps replaced by a recorder: no simulation runs, the store it was given is kept."""
    seen = []
    monkeypatch.setattr(P, "run_sweeps", lambda store, T=None, extra=(), echo=print: seen.append(Path(store)) or [0])
    return seen


@pytest.mark.parametrize("env_store", [False, True])
def test_default_store_is_inside_out(tmp_path, monkeypatch, sweeps, capsys, env_store):
    monkeypatch.chdir(tmp_path)
    if env_store:
        monkeypatch.setenv("FPIRHC_STORE", str(tmp_path / "users_store"))
    else:
        monkeypatch.delenv("FPIRHC_STORE", raising=False)
    out = tmp_path / "out"
    assert P.main(["--out", str(out)]) == 0
    assert sweeps == [out.absolute() / P.STORE_SUBDIR]
    assert f"store: {out.absolute() / P.STORE_SUBDIR}" in capsys.readouterr().out
    assert not (tmp_path / "results").exists() and not (tmp_path / "users_store").exists()
    assert (out / "claims.md").is_file()  # read from the (empty) store inside out: every claim not measurable
    assert "not measurable" in (out / "claims.md").read_text()


def test_store_flag_wins(tmp_path, monkeypatch, sweeps):
    monkeypatch.chdir(tmp_path)
    mine = tmp_path / "mine"
    assert P.main(["--out", str(tmp_path / "out"), "--store", str(mine)]) == 0
    assert sweeps == [mine.absolute()]


def test_write_outputs_reads_the_store_inside_out_by_default(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    seen = []
    real = P.load
    monkeypatch.setattr(P, "load", lambda store=None, **kw: seen.append(store) or real(store, **kw))
    P.write_outputs(None, tmp_path / "o", T=0.1, echo=lambda *a: None)
    assert seen and all(Path(s) == (tmp_path / "o").absolute() / P.STORE_SUBDIR for s in seen)
    assert not (tmp_path / "results").exists()
