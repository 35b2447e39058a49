"""``python -m fpirhc.bench``: the benchmark (code in :mod:`fpirhc.bench.harness`, re-exported here)."""
from .harness import *  # noqa: F401,F403
from .harness import __all__, main  # noqa: F401
