"""``from fpirhc import store``: the Parquet result store; the code is :mod:`fpirhc.runs.store` (re-exported).

``python -m fpirhc.store compact [--store PATH]`` rebuilds the store's compacted runs index
(:mod:`fpirhc.runs.index`); :func:`main` is that command.
"""
import sys as _sys

from .runs.index import compact  # noqa: F401
from .runs.store import *  # noqa: F401,F403
from .runs.store import __all__  # noqa: F401


def main(argv=None) -> int:
    """``python -m fpirhc.store compact [--store PATH]`` (exit 0; 2 if PATH is not a store)."""
    import argparse

    from .runs.index import summary_line
    from .runs.store import resolve_store

    ap = argparse.ArgumentParser(prog="python -m fpirhc.store", description="fpirhc result store maintenance")
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("compact", help="rebuild the compacted runs index (<store>/index/runs.parquet)")
    c.add_argument("--store", default=None, help="store folder (default $FPIRHC_STORE or ./results)")
    a = ap.parse_args(argv)
    store = resolve_store(a.store)
    if not (store / "runs").is_dir():
        print(f"python -m fpirhc.store: error: {store} is not a store (no runs/ folder)", file=_sys.stderr)
        return 2
    print(summary_line(compact(store)))
    return 0


if __name__ == "__main__":
    _sys.exit(main())
