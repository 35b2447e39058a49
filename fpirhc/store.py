"""``from fpirhc import store``: the Parquet result store; the code is :mod:`fpirhc.runs.store` (re-exported).

``python -m fpirhc.store compact [--store PATH]`` rebuilds the store's compacted runs index
(:mod:`fpirhc.runs.index`).
"""
import sys as _sys

from .runs.index import compact, main  # noqa: F401
from .runs.store import *  # noqa: F401,F403
from .runs.store import __all__  # noqa: F401

if __name__ == "__main__":
    _sys.exit(main())
