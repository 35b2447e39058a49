"""A sweep's start-up before Hydra runs its jobs: the local pool started early, the kernels warmed up once.

:func:`start_pool_early` forks the pool's workers while Hydra composes, once this checkout's kernel cache is
written (:func:`kernels_cached`); before that, the driver compiles or loads the kernels itself, once
(:func:`warm_kernels`), so that the workers load the on-disk cache instead of each compiling the same kernels.
The driver loads numba only here.
"""
from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import Optional

from . import hydra as _hydra
from .prepare import PROG
from .store import Store, code_fingerprint

__all__ = ["start_pool_early", "warm_kernels", "kernels_cached", "POOL_LAUNCHER"]

POOL_LAUNCHER = "parallel"
"""The ``hydra/launcher`` option of the pool launcher (the default in conf/config.yaml)."""


def _arg(args: list[str], key: str) -> Optional[str]:
    v = next((a.split("=", 1)[1] for a in args if a.split("=", 1)[0] == key), None)
    return None if v is None else v.strip("'\"")


def _pool_settings(args: list[str]) -> Optional[dict]:
    """n_jobs and backend of the pool launcher if this sweep uses it, else None."""
    if (_arg(args, "hydra/launcher") or POOL_LAUNCHER) != POOL_LAUNCHER:
        return None
    import yaml

    conf = yaml.safe_load((_hydra.conf_dir() / "hydra" / "launcher" / f"{POOL_LAUNCHER}.yaml").read_text()) or {}
    n_jobs = _arg(args, "hydra.launcher.n_jobs")
    return {"n_jobs": int(n_jobs) if n_jobs is not None else int(conf.get("n_jobs", 2)),
            "backend": _arg(args, "hydra.launcher.backend") or conf.get("backend", "fork")}


def start_pool_early(args: list[str], specs):
    """If at least two jobs will be computed on a local pool of several workers, start it while Hydra sets up.

    ``specs``: the sweep's first jobs (an iterable; at most :data:`_LOOK_AHEAD` are looked at). The fork pool,
    once this machine's kernel cache is written (:func:`kernels_cached`): its workers are forked now and each
    loads the kernels, in parallel with the driver. Otherwise the kernels are compiled or loaded here, once
    (:func:`warm_kernels`: workers started before the cache is written would each compile them), and a loky
    pool's workers start.
    """
    pool = _pool_settings(args)
    if pool is None or pool["n_jobs"] == 1 or (pool["backend"] == "dask" and _arg(args, "hydra.launcher.address")):
        return
    from .jobs import BULK_AGE

    code, todo, store = code_fingerprint(), [], None
    for i, s in enumerate(specs):
        if i >= _LOOK_AHEAD:
            break
        store = store or Store(s.store)
        if s.force or not store.is_complete(s.run_id, code, s.record, s.record_every, max_age=BULK_AGE):
            todo.append(s)
            if len(todo) == 2:
                if pool["backend"] == "fork" and kernels_cached():
                    from .launcher import fork_early
                    fork_early(pool["n_jobs"], todo[0].config)
                    return
                warm_kernels()
                if pool["backend"] == "loky":
                    from .launcher import warm_up
                    warm_up(pool["n_jobs"], todo[0].config)
                return


_LOOK_AHEAD = 64


_WARM: dict = {}


def _warm_kernels() -> float:
    """:func:`fpirhc.method.warmup.warm_up`, imported when called (the driver loads numba only to warm up)."""
    from ..method.warmup import warm_up

    return warm_up()


_CACHED_MARK = "warmed-up"
"""Files in the kernel cache folder, one per checkout, written after a warm-up there succeeded (:func:`kernels_cached`)."""


def _marker() -> Optional[Path]:
    """The warm-up marker (None when not compiling): one per version of the sources where every checkout shares
    the compiled kernels (:data:`fpirhc.method._cache.SHARED`); else one per checkout, because numba then keeps
    the kernels compiled from each source path apart and a marker per cache folder alone took a second checkout
    for warm and let every worker of it compile the same kernels."""
    import hashlib

    from ..method._cache import CACHE_DIR, SHARED

    if CACHE_DIR is None:
        return None
    if SHARED:  # one compiled copy for every checkout of these sources: one marker
        return Path(CACHE_DIR) / _CACHED_MARK
    where = str(Path(__file__).resolve().parent.parent / "method")
    return Path(CACHE_DIR) / f"{_CACHED_MARK}-{hashlib.sha256(where.encode()).hexdigest()[:12]}"


def kernels_cached() -> bool:
    """True when this version's kernels are compiled on this machine for this checkout (or not compiled at all)."""
    mark = _marker()
    return mark is None or mark.is_file()


def warm_kernels() -> Optional[float]:
    """Compile (first time on a machine) or load the method's kernels in this process, once; seconds taken.

    Called before the workers start, so they load the on-disk cache instead of each compiling the same
    kernels (:mod:`fpirhc.method.warmup`); a failure only warns.
    """
    if "done" in _WARM:
        return _WARM.get("done")
    try:
        _WARM["done"] = secs = float(_warm_kernels())
    except Exception as e:  # noqa: BLE001 - a head start only; the jobs compile what they need
        _WARM["done"] = None
        print(f"[{PROG}] warning: kernel warm-up failed: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
        return None
    if secs > 0.05:
        print(f"[{PROG}] kernels compiled/loaded once before the workers start ({secs:.1f}s)", flush=True)
    mark = _marker()
    if mark is not None:
        with contextlib.suppress(OSError):
            mark.touch()
    return secs
