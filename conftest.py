"""pytest's root hooks (the fixtures are in tests/conftest.py).

The method's kernels are compiled once, before pytest-xdist's workers start (``make test``: ``-n 2``): on a
machine whose kernel cache for this version is not written yet (a fresh clone, an edit of fpirhc/method), the
controller compiles them into the on-disk cache first, as ``python -m fpirhc.sweep`` does before its pool
forks. Otherwise both test workers, and every sweep subprocess a test starts meanwhile, compile the same kernels
at once, each for minutes on a loaded 2-core machine, which is where a cold ``make test`` lost its time and its
timeouts. With the cache written (a warm machine) this costs a file check.
"""
from __future__ import annotations


def pytest_configure(config):
    if hasattr(config.option, "loadscopereorder"):  # pytest-xdist >= 3.8: keep the order below (LONG_FIRST)
        config.option.loadscopereorder = False
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None):
        return  # an xdist worker (the controller has warmed up), or a serial run: it compiles as it goes, once
    from fpirhc.method._cache import ENABLED

    if not ENABLED:
        return
    from fpirhc.runs.warm import kernels_cached, warm_kernels

    if not kernels_cached():
        warm_kernels()


LONG_FIRST = ("test_bench.py", "test_sweep.py", "test_tune.py", "test_hydra_plugins.py", "test_faults_28.py",
              "test_faults.py", "test_paper.py", "test_index.py", "test_readings.py", "test_runner.py")
"""The test files that take longest (their subprocess sweeps, the bench's quick run, Hydra's suites), longest first
as measured in one ``make test`` (``--durations``): they start first. xdist's own order (``--loadscope-reorder``,
its default since 3.5 and switchable since 3.8, turned off above: files with the most tests first) started them
last: the one-test Hydra suites (124 s) was the last file handed out, one worker running it while the other idled."""


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FIRST)))  # stable: a file's tests keep their order
