"""``python -m fpirhc.analysis``: the command; the code is :mod:`fpirhc.results.analysis` (this module re-exports it).

``python -m fpirhc.analysis study NAME``: an Optuna study of the store (:mod:`fpirhc.results.study`).
"""
import sys as _sys

from .results.analysis import *  # noqa: F401,F403
from .results.analysis import __all__, main  # noqa: F401


def _cli(argv=None) -> int:
    argv = list(_sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["study"]:
        from .results.study import main as study_main
        return study_main(argv[1:])
    return main(argv)


if __name__ == "__main__":
    _sys.exit(_cli())
