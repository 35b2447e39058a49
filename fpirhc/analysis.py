"""``python -m fpirhc.analysis``: the command; the code is :mod:`fpirhc.results.analysis` (this module re-exports it)."""
import sys as _sys

from .results.analysis import *  # noqa: F401,F403
from .results.analysis import __all__, main  # noqa: F401

if __name__ == "__main__":
    _sys.exit(main())
