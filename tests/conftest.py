"""Suite-wide: the benchmark's quick run goes last.

``tests/test_bench.py`` runs ``python -m fpirhc.bench --quick`` in a subprocess. Run first on a cold kernel
cache (a clean CI machine), that subprocess compiles most of the method's kernels itself: 285 s of a 744 s
suite, measured on a 2-core machine. Run last, it loads what the rest of the suite compiled and cached
(the quick run takes 15 s on a warm cache). Only the order changes; every test still runs.
"""
from __future__ import annotations

LAST = ("test_bench.py",)


def pytest_collection_modifyitems(session, config, items):
    last = [item for item in items if item.path.name in LAST]
    if last:
        items[:] = [item for item in items if item.path.name not in LAST] + last
