"""(Run in a process of its own by tests/test_hydra_plugins.py: the suites' Hydra apps must not share a process
with the other tests, whose Hydra runs leave state behind.)

Hydra's own plugin-author suites (``hydra.test_utils.launcher_common_tests``) run against fpirhc's plugins, as
Hydra's plugins run them: the chunked submitit launcher (one and two configs per array task) with the launcher
suite and the integration suite, and ``hydra/sweeper=fpirhc`` with the batched-sweeper suite. Hydra's
``basic`` launcher and ``submitit_local`` are the controls (they pass the same suites unchanged).

The pool launcher (``hydra/launcher=parallel``) runs fpirhc's own jobs only and refuses another app's task
(tests/test_launcher.py), so the suites, whose tasks are Hydra's test apps, do not apply to it.
"""
from __future__ import annotations

import pytest
from hydra.core.plugins import Plugins
from hydra.plugins.launcher import Launcher
from hydra.plugins.sweeper import Sweeper
from hydra.test_utils.launcher_common_tests import BatchedSweeperTestSuite, IntegrationTestSuite, LauncherTestSuite

pytest.importorskip("hydra_plugins.hydra_submitit_launcher")

CHUNKED = "submitit_local_chunked"
LOCAL = ["hydra.launcher.timeout_min=2"]


def test_the_plugins_are_discovered_by_hydras_scan():
    """Found by Hydra's own plugin discovery (no registration by hand), as the suites' subprocesses need."""
    launchers = {p.__name__ for p in Plugins.instance().discover(Launcher)}
    sweepers = {p.__name__ for p in Plugins.instance().discover(Sweeper)}
    assert {"LocalChunkedLauncher", "SlurmChunkedLauncher", "PoolLauncher"} <= launchers
    assert "PreparedSweeper" in sweepers


@pytest.mark.parametrize("launcher_name, overrides", [
    pytest.param("basic", [], id="basic-control"),
    pytest.param("submitit_local", LOCAL, id="submitit_local-control"),
    pytest.param(CHUNKED, LOCAL + ["hydra.launcher.chunk_size=1"], id="chunked-1"),
    pytest.param(CHUNKED, LOCAL + ["hydra.launcher.chunk_size=2"], id="chunked-2"),
])
class TestLaunchers(LauncherTestSuite):
    pass


@pytest.mark.parametrize("task_launcher_cfg, extra_flags", [
    pytest.param({}, ["-m", "hydra/hydra_logging=disabled", "hydra/job_logging=disabled", f"hydra/launcher={name}",
                      "hydra.launcher.timeout_min=1"] + extra, id=ident)
    for name, extra, ident in (("submitit_local", [], "submitit_local-control"),
                               (CHUNKED, ["hydra.launcher.chunk_size=1"], "chunked-1"),
                               (CHUNKED, ["hydra.launcher.chunk_size=2"], "chunked-2"))
])
class TestIntegration(IntegrationTestSuite):
    pass


@pytest.mark.parametrize("launcher_name, overrides", [
    pytest.param("basic", ["hydra/sweeper=basic", "hydra.sweeper.max_batch_size=2"], id="basic-sweeper-control"),
    pytest.param("basic", ["hydra/sweeper=fpirhc", "hydra.sweeper.max_batch_size=2"], id="fpirhc-sweeper"),
])
class TestSweeperBatches(BatchedSweeperTestSuite):
    pass
