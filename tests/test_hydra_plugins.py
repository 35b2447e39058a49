"""Hydra's plugin-author suites against fpirhc's plugins (tests/hydra_suites.py), in a pytest process of their own:
every case passes; with FPIRHC_HYDRA_SUITE_CONTROLS=1 the controls too (Hydra's basic and submitit_local
launchers, its basic sweeper).

The chunked launcher at two configs a task and ``hydra/sweeper=fpirhc`` (21 of the 72 cases) run against the
installed wheel instead, in tests/test_sweep.py::test_built_wheel_runs_from_another_directory (the same code, the
shipped install): each case runs once in ``make test`` (this test: 124 s -> 67 s at load 1-2; the wheel's: 51 s -> 49 s)."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
WHEEL_CASES = "chunked-2 or fpirhc-sweeper"
"""The suites' cases run against the built wheel (tests/test_sweep.py), not here."""
CONTROLS_ENV = "FPIRHC_HYDRA_SUITE_CONTROLS"
"""Set to 1: the controls (Hydra's own basic and submitit_local launchers and basic sweeper, 30 of the 51 cases
here) run too. They test Hydra on this machine, not fpirhc (they show that a failing case is the environment's),
and took 60% of this test's 229 s at load 3.5, so ``make test`` leaves them out."""


@pytest.mark.slow
def test_hydras_plugin_suites_pass_for_fpirhcs_plugins(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    env = {**os.environ, "FPIRHC_NUMBA": "0", "PYTHONUNBUFFERED": "1"}
    env.pop("PYTEST_XDIST_WORKER", None)
    controls = os.environ.get(CONTROLS_ENV) == "1"
    pick = f"not ({WHEEL_CASES})" + ("" if controls else " and not control")
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:warnings",
                        "-p", "no:xdist", str(HERE / "hydra_suites.py"), "--rootdir", str(tmp_path), "-k", pick],
                       cwd=tmp_path, capture_output=True, text=True, env=env, timeout=1800)
    tail = p.stdout[-4000:] + p.stderr[-2000:]
    counts = r"\b51 passed, 21 deselected\b" if controls else r"\b21 passed, 51 deselected\b"
    assert p.returncode == 0 and re.search(counts, p.stdout) and "failed" not in p.stdout, tail
