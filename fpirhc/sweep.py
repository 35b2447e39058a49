"""``python -m fpirhc.sweep``: the command; the code is :mod:`fpirhc.runs.sweep` (this module re-exports it)."""
import sys as _sys

from .runs.sweep import *  # noqa: F401,F403
from .runs.sweep import __all__, main  # noqa: F401

if __name__ == "__main__":
    _sys.exit(main())
