"""Where the compiled kernels live, known without loading numba (a sweep's driver checks it before it forks).

``FPIRHC_NUMBA=0`` (read at import) turns compiling off: the kernels run as plain Python.
"""
from __future__ import annotations

import os

__all__ = ["ENABLED", "CACHE_DIR", "NO_KERNELS", "SHARED"]

NO_KERNELS = ("__init__.py", "_ipopt.py", "closed_loop.py", "result.py", "warmup.py")
"""The method's modules that define no compiled function and that no compiled function reads from (Python glue:
the result tables and summary, the closed loop's Python side, the IPOPT reference): left out of the cache's
hash, so that editing them does not recompile every kernel (tests/test_runner.py checks they hold no kernel)."""

ENABLED = os.environ.get("FPIRHC_NUMBA", "1") != "0"
"""True: the kernels are compiled by numba; False (``FPIRHC_NUMBA=0``): they run as plain Python."""


def _cache_dir() -> str:
    """Where numba keeps the compiled kernels: a folder named after a hash of this package's sources.

    numba checks a cached function against its own file only, not against the helpers it inlines from other
    files (ipow, the costs, the deformation, the Euler step): after an edit to one of those, a kernel of
    another file would load stale machine code. A folder per source fingerprint makes any edit recompile
    (of a module that holds compiled code: :data:`NO_KERNELS` are left out).
    ``NUMBA_CACHE_DIR``, if set, is the parent folder (or, inherited from a parent process, a version's folder).
    """
    import hashlib
    from pathlib import Path

    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(here.glob("*.py")):
        if f.name in NO_KERNELS:
            continue
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    name = f"numba-{h.hexdigest()[:16]}"
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "fpirhc")
    # a child process inherits the NUMBA_CACHE_DIR its parent set to its own version's folder (_compile sets it
    # before numba loads): that folder is this version's, or another version's beside it, never a parent
    if os.path.basename(os.path.normpath(base)).startswith("numba-"):
        base = os.path.dirname(os.path.normpath(base))
    return os.path.join(base, name)


CACHE_DIR = _cache_dir() if ENABLED else None
"""The folder of the compiled kernels of this version of the sources (None when not compiling)."""

SHARED_FROM = (0, 68)
"""The numba version from which the kernels of every checkout of the same sources share one compiled copy
(:func:`fpirhc.method._compile.share_across_checkouts`): numba stamps a cached function with a hash of its
source file's contents (before: its modification time, which differs between checkouts)."""


def _shared() -> bool:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return tuple(int(x) for x in version("numba").split(".")[:2]) >= SHARED_FROM
    except (PackageNotFoundError, ValueError):
        return False


SHARED = ENABLED and _shared()
"""True when every checkout of this version of the sources loads one compiled copy of the kernels, in
``CACHE_DIR/method`` (known without loading numba); False: numba keeps a copy per checkout path."""
