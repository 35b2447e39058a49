"""``python -m fpirhc.paper``: the command; the code is :mod:`fpirhc.results.paper` (this module re-exports it)."""
import sys as _sys

from .results.paper import *  # noqa: F401,F403
from .results.paper import __all__, main  # noqa: F401

if __name__ == "__main__":
    _sys.exit(main())
