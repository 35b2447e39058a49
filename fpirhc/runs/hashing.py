"""SHA-256 of a store's data files: each file hashed once per process while its size, modification time and inode
stay the same (:func:`sha`), and the files a caller will ask for next hashed ahead on one background thread
(:func:`ahead`), so that a sweep's cached decisions hash on the second core while the driver composes.

hashlib releases the GIL while it hashes, so the background thread does not slow the driver. A file hashed
ahead and changed before it is asked for is hashed again (the answer is for the file as it is when asked). A
forked child (a pool worker) forgets the hashes in flight: the thread that computes them is not in the child.
"""
from __future__ import annotations

import hashlib
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Iterable, Optional

__all__ = ["sha", "ahead", "AHEAD_FILES"]

AHEAD_FILES = 16
"""At most this many files are hashed ahead at a time (a batch's steps and horizons files: 8 batches)."""

_HASHED: dict = {}
"""{(path, size, mtime_ns, ino): sha256 hex} of the files hashed in this process."""
_PENDING: dict = {}
"""{(path, size, mtime_ns, ino): Future} of the files being hashed ahead."""
_AHEAD: set = set()
"""The paths :func:`ahead` was given (each is hashed ahead once: asked for again, it is not even stat'ed)."""
_LOCK = threading.Lock()
_POOL: list = []


def _key(path) -> Optional[tuple]:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return str(path), st.st_size, st.st_mtime_ns, st.st_ino


def _digest(path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _hash(path, key: tuple) -> None:
    """Hash ``path`` (stat'ed as ``key``) and keep the digest if the file stayed as it was meanwhile."""
    try:
        digest = _digest(path)
        if _key(path) == key:
            _HASHED[key] = digest
    except OSError:
        pass
    finally:
        with _LOCK:
            _PENDING.pop(key, None)


def sha(path) -> Optional[str]:
    """SHA-256 hex digest of the file ``path`` (None if it cannot be read)."""
    key = _key(path)
    if key is None:
        return None
    if key not in _HASHED:
        with _LOCK:
            fut = _PENDING.get(key)
        if fut is not None:
            fut.result()
        if key not in _HASHED:  # not hashed ahead, or changed while it was
            try:
                digest = _digest(path)
            except OSError:
                return None
            if _key(path) != key:  # changed while hashed here: the digest of the file as it is now
                return sha(path)
            _HASHED[key] = digest
    return _HASHED[key]


def ahead(paths: Iterable) -> None:
    """Start hashing ``paths`` (those not hashed or in flight, up to :data:`AHEAD_FILES` in flight) on the
    background thread; :func:`sha` of one of them then waits for its digest instead of hashing it again."""
    with _LOCK:
        for p in paths:
            if len(_PENDING) >= AHEAD_FILES:
                return
            if p in _AHEAD:
                continue
            _AHEAD.add(p)
            key = _key(p)
            if key is None or key in _HASHED or key in _PENDING:
                continue
            if not _POOL:
                _POOL.append(ThreadPoolExecutor(1, thread_name_prefix="fpirhc-hash"))
            _PENDING[key] = _POOL[0].submit(_hash, p, key)


def _forget_in_child() -> None:
    global _LOCK
    _LOCK = threading.Lock()
    _PENDING.clear()
    _AHEAD.clear()
    _POOL.clear()


os.register_at_fork(after_in_child=_forget_in_child)
