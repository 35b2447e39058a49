"""Provenance of a stored run: its id (a hash of its configuration), the fingerprint of the code that computed
its numbers, and the git commit of the checkout it ran from. :mod:`fpirhc.runs.store` re-exports them."""
from __future__ import annotations

import functools
import hashlib
import json
import os
import subprocess
from pathlib import Path
from typing import Optional

import numpy as np

__all__ = ["run_id", "RunIds", "SIMULATION_MODULES", "source_fingerprint", "code_fingerprint", "git_commit"]


def run_id(config) -> str:
    """Stable 16-hex-digit id of a :class:`~fpirhc.runs.config.SimulationConfig` (or of its flat dict).

    SHA-256 of the sorted JSON of :func:`fpirhc.runs.config.flatten`: independent of paths, times and the
    order keys were given in; ``horizon=6`` and ``horizon=6.0`` give the same id (typed config). A key of
    :data:`fpirhc.runs.config.LATER_KEYS` is left out while it holds the value that gives the earlier behaviour.
    """
    from .config import LATER_KEYS, flatten

    flat = config if isinstance(config, dict) else flatten(config)
    flat = {k: v for k, v in flat.items() if not (k in LATER_KEYS and v == LATER_KEYS[k])}
    text = json.dumps(flat, sort_keys=True, separators=(",", ":"), default=_json_default)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class RunIds:
    """:func:`run_id` of many flat configs made from one ``base`` flat config by changing a few values (a
    sweep's jobs): each value the config shares with the base (the same object) takes the base's JSON text,
    made once, instead of being encoded again; the same text, so the same id, as :func:`run_id` (tested)."""

    def __init__(self, base: dict):
        from .config import LATER_KEYS

        self.base = base
        self._later = LATER_KEYS
        self._items = [(k, base[k], None if k in LATER_KEYS and base[k] == LATER_KEYS[k] else _member(k, base[k]))
                       for k in sorted(base)]
        """(key, the base's value, its ``"key":value`` text or None where :func:`run_id` leaves it out), sorted."""

    def __call__(self, flat: dict) -> str:
        if flat.keys() != self.base.keys():
            return run_id(flat)
        parts, later = [], self._later
        for k, b, t in self._items:
            v = flat[k]
            if v is b:
                if t is not None:
                    parts.append(t)
            elif not (k in later and v == later[k]):
                parts.append(_member(k, v))
        return hashlib.sha256(("{" + ",".join(parts) + "}").encode()).hexdigest()[:16]


def _member(k: str, v) -> str:
    """``"k":v`` as :func:`run_id`'s ``json.dumps`` writes it inside the object."""
    return json.dumps({k: v}, sort_keys=True, separators=(",", ":"), default=_json_default)[1:-1]


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (np.ndarray, tuple)):
        return list(v)
    raise TypeError(f"not JSON serialisable: {v!r}")


_GIT: dict = {}


SIMULATION_MODULES = ("method/*.py", "runs/config.py", "runs/plants.py", "runs/scenarios.py", "runs/simulate.py",
                      "runs/validate.py")
"""The sources whose code decides a run's numbers (globs under the package; the store, sweep and analysis code
does not), and the validation a stored run passed (a cached job's config is not validated again)."""


def source_fingerprint(patterns=None) -> str:
    """Hash of the package's sources matching ``patterns`` (globs under the package; None = every .py file)."""
    pkg = Path(__file__).resolve().parent.parent
    patterns = ("**/*.py",) if patterns is None else patterns
    files = sorted({f for pat in patterns for f in pkg.glob(pat) if "__pycache__" not in f.parts})
    h = hashlib.sha256()
    for f in files:
        h.update(f.relative_to(pkg).as_posix().encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """Hash of the simulation modules' source: a stored result computed by other code is not reused.

    The run id stays the hash of the config (so the same run keeps its files); the fingerprint is stored
    in the runs row (column ``code``) and :meth:`Store.is_complete` compares it.
    """
    return source_fingerprint(SIMULATION_MODULES)


def git_commit() -> Optional[str]:
    """``git rev-parse HEAD`` of the source checkout fpirhc runs from (``-dirty`` if modified), else None.

    Env ``FPIRHC_GIT_COMMIT`` wins (the sweep driver sets it once for all its jobs).
    """
    env = os.environ.get("FPIRHC_GIT_COMMIT")
    if env is not None:
        return env or None
    if "commit" not in _GIT:
        src = Path(__file__).resolve().parents[2]  # the checkout: fpirhc/runs/provenance.py -> the repository
        commit = None
        if not (src / ".git").exists():  # an installed wheel: no checkout to ask
            _GIT["commit"] = None
            return None
        try:
            out = subprocess.run(["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True, text=True,
                                 timeout=10)
            if out.returncode == 0:
                commit = out.stdout.strip()
                dirty = subprocess.run(["git", "-C", str(src), "status", "--porcelain", "--untracked-files=no"],
                                       capture_output=True, text=True, timeout=10)
                if dirty.returncode == 0 and dirty.stdout.strip():
                    commit += "-dirty"
        except (OSError, subprocess.SubprocessError):
            commit = None
        _GIT["commit"] = commit
    return _GIT["commit"]
