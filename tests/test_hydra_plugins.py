"""Hydra's plugin-author suites against fpirhc's plugins (tests/hydra_suites.py), in a pytest process of their own:
every case passes, the controls (Hydra's basic and submitit_local launchers, its basic sweeper) included."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


@pytest.mark.slow
def test_hydras_plugin_suites_pass_for_fpirhcs_plugins(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    env = {**os.environ, "FPIRHC_NUMBA": "0", "PYTHONUNBUFFERED": "1"}
    env.pop("PYTEST_XDIST_WORKER", None)
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:warnings",
                        "-p", "no:xdist", str(HERE / "hydra_suites.py"), "--rootdir", str(tmp_path)],
                       cwd=tmp_path, capture_output=True, text=True, env=env, timeout=1800)
    tail = p.stdout[-4000:] + p.stderr[-2000:]
    assert p.returncode == 0 and re.search(r"\b72 passed\b", p.stdout) and "failed" not in p.stdout, tail
