"""Fixtures shared by the test files."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def kernels():
    """The method's kernels compiled (first time on a machine) or loaded in this test process, once.

    A test that forks pool workers asks for it, as ``python -m fpirhc.sweep`` warms its driver before the workers
    start: forked workers then inherit the loaded kernels, and no job pays the load (about 1 s, over 3 s at load
    6; minutes with a cold cache) in its first run in a fresh worker. Without it, that load counted against
    ``job_timeout`` in tests/test_launcher.py, and the bystanders rerun on the replacement pool timed out."""
    from fpirhc.method.warmup import warm_up

    return warm_up()
