"""Run locks of the store: ``<store>/locks/<run_id>.lock``, never empty, taken over only when provably stale.

Taking a lock: the holder (JSON: pid, host, time) is written to a hidden temp file in ``locks/``, fsynced,
and hard-linked to the lock's name with :func:`os.link` (atomic; fails if the lock exists). So a lock
exists only with its holder written: a full disk fails the temp write and creates no lock at all.

An existing lock is stale (taken over) when

* its holder is on this host and its pid is dead, or is alive but started after the lock was written
  (the pid was reused);
* it is empty (left by an older fpirhc, which created a lock and then wrote it) and older than
  :data:`UNWRITTEN_GRACE` seconds: a younger one may be being written;
* it holds bytes that are no holder (damaged): a lock is linked into place complete, so this is never a write
  in progress;
* its holder is on another host and the lock has not been touched for :data:`LEASE` seconds: a holder
  touches its locks every :data:`HEARTBEAT` seconds while it holds them (a background thread; a lock is one
  inode however many runs' names link to it, so one touch renews them all), so a lock whose holder died on
  another node is free after the lease, without ``force``;
* ``force`` and the holder is on another host.

The lease compares the lock's modification time with this host's clock: hosts sharing a store need clocks
within a minute or so of each other (NTP), far below the lease.
A stale lock is taken over by renaming it to a unique name first, so two jobs taking over the same stale
lock never delete each other's fresh lock.
"""
from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
import time
from pathlib import Path

__all__ = ["LockHeld", "hold", "hold_many", "holder", "is_held", "UNWRITTEN_GRACE", "LEASE", "HEARTBEAT"]

UNWRITTEN_GRACE = 60.0
"""Seconds an empty/unreadable lock is honoured (it may be being written by an older fpirhc)."""
LEASE = 600.0
"""Seconds a lock of another host is honoured after its holder last touched it."""
HEARTBEAT = 60.0
"""Seconds between a holder's touches of the locks it holds (a tenth of the lease)."""

_BEATING: dict = {}
"""{key: (a lock path, when last touched)} of this process's holds, which the heartbeat thread touches;
``"thread"``: (pid, that thread)."""
_BEAT_LOCK = threading.Lock()


def _beat_loop(pid: int):
    while True:
        time.sleep(min(HEARTBEAT, 1.0))
        now = time.monotonic()
        with _BEAT_LOCK:
            if os.getpid() != pid:  # a fork's copy of this thread's state: not this process's thread
                return
            due = [(k, p) for k, (p, last) in _BEATING.items() if k != "thread" and now - last >= HEARTBEAT]
            for k, p in due:
                _BEATING[k] = (p, now)
        for _, p in due:
            with contextlib.suppress(OSError):
                os.utime(p)


def _beating(key, path: Path):
    """Touch ``path`` every :data:`HEARTBEAT` seconds from now until :func:`_stop_beating` of ``key``."""
    with _BEAT_LOCK:
        t = _BEATING.get("thread")
        if t is not None and t[0] != os.getpid():  # a forked child: its parent's holds are not its own
            _BEATING.clear()
            t = None
        _BEATING[key] = (path, time.monotonic())
        if t is None or not t[1].is_alive():
            th = threading.Thread(target=_beat_loop, args=(os.getpid(),), name="fpirhc-lock-heartbeat", daemon=True)
            _BEATING["thread"] = (os.getpid(), th)
            th.start()


def _stop_beating(key):
    with _BEAT_LOCK:
        _BEATING.pop(key, None)


class LockHeld(RuntimeError):
    """Another live job holds the lock of this run."""


def pid_alive(pid: int) -> bool:
    """True if process ``pid`` runs on this host (a zombie, dead but not yet reaped, counts as dead)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def _pid_started_after(pid: int, t: float) -> bool:
    """True if process ``pid`` started after epoch time ``t`` (Linux /proc; else False: cannot tell)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        ticks = int(stat.rsplit(")", 1)[1].split()[19])
        boot = next(float(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                    if line.startswith("btime "))
        # a margin for the clock: a live holder started before it wrote its lock; a reused pid much later
        return boot + ticks / os.sysconf("SC_CLK_TCK") > t + 30.0
    except (OSError, ValueError, IndexError, StopIteration):
        return False


def holder(path: Path):
    """``(holder dict or None, os.stat_result)`` of an existing lock; raises FileNotFoundError if gone."""
    with open(path, "rb") as f:
        st = os.fstat(f.fileno())
        data = f.read()
    try:
        held = json.loads(data.decode() or "null")
        return (held if isinstance(held, dict) and "pid" in held else None), st
    except (ValueError, UnicodeDecodeError):
        return None, st


def _stale(held, st, me: dict, force: bool) -> str:
    """Why the lock is stale ('' if it is held)."""
    if held is None:
        if st.st_size:  # bytes that are no holder: never a write in progress (a lock is linked complete)
            return "its content is no holder (damaged)"
        age = time.time() - st.st_mtime
        return f"no holder written, {age:.0f}s old" if age > UNWRITTEN_GRACE else ""
    same_host = held.get("host") == me["host"]
    try:
        pid, t = int(held.get("pid")), float(held.get("time", 0.0))
    except (TypeError, ValueError):
        return "unreadable holder"
    if same_host and not pid_alive(pid):
        return f"pid {pid} is dead"
    if same_host and _pid_started_after(pid, t):
        return f"pid {pid} was reused"
    idle = time.time() - st.st_mtime
    if not same_host and idle > LEASE:
        return f"its holder on {held.get('host')} has not renewed it for {idle:.0f}s (lease {LEASE:.0f}s)"
    if force and not same_host:
        return "force=true"
    return ""


def is_held(path: Path) -> bool:
    """True while the lock file ``path`` exists and would be honoured (its holder live, or within its lease)."""
    try:
        held, st = holder(Path(path))
    except FileNotFoundError:
        return False
    except OSError:
        return True
    me = {"pid": os.getpid(), "host": socket.gethostname(), "time": time.time()}
    return not _stale(held, st, me, force=False)


def _write_temp(d: Path, me: dict) -> Path:
    tmp = d / f".lock.{me['pid']}.{time.monotonic_ns()}.tmp"
    fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(json.dumps(me).encode())
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return tmp


def _take_over(path: Path, st) -> None:
    """Move the stale lock ``path`` (the file of stat ``st``) out of the way, never someone else's."""
    grave = path.parent / f".{path.name}.{os.getpid()}.{time.monotonic_ns()}.stale"
    try:
        os.rename(path, grave)
    except FileNotFoundError:
        return
    try:
        if os.stat(grave).st_ino != st.st_ino:  # replaced meanwhile by a fresh lock: put it back
            with contextlib.suppress(FileExistsError):
                os.link(grave, path)
    finally:
        with contextlib.suppress(OSError):
            grave.unlink()


@contextlib.contextmanager
def hold(path: Path, rid: str, force: bool = False):
    """Hold the lock file ``path`` of run ``rid`` while inside (see the module docstring)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    me = {"pid": os.getpid(), "host": socket.gethostname(), "time": time.time()}
    tmp = _write_temp(path.parent, me)
    try:
        why = _link_or_refuse(tmp, path, rid, me, force)
        if why:
            raise LockHeld(why)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
    key = ("hold", str(path), me["time"])
    _beating(key, path)
    try:
        yield path
    finally:
        _stop_beating(key)
        with contextlib.suppress(OSError):
            held, _ = holder(path)
            if held is not None and held.get("pid") == me["pid"] and held.get("time") == me["time"]:
                path.unlink()


def _link_or_refuse(tmp: Path, path: Path, rid: str, me: dict, force: bool) -> str:
    """Link the holder file ``tmp`` as lock ``path``: '' if taken, else why it is held by another."""
    for _ in range(5):
        try:
            os.link(tmp, path)
            return ""
        except FileExistsError:
            pass
        try:
            held, st = holder(path)
        except FileNotFoundError:
            continue
        if not _stale(held, st, me, force):
            who = f"pid {held.get('pid')} on {held.get('host')}" if held else "a job still writing its lock"
            return f"run {rid} is being computed by {who} (lock {path})"
        _take_over(path, st)
    return f"could not take the lock {path}"


@contextlib.contextmanager
def hold_many(paths: dict, force: bool = False):
    """Hold the locks ``{rid: path}`` while inside, all with one holder (one file written and fsynced, then
    hard-linked under each lock's name); yields ``{rid: why}`` of the locks another live job holds (not taken)."""
    if not paths:
        yield {}
        return
    d = Path(next(iter(paths.values()))).parent
    d.mkdir(parents=True, exist_ok=True)
    me = {"pid": os.getpid(), "host": socket.gethostname(), "time": time.time()}
    tmp = _write_temp(d, me)
    taken, refused = [], {}
    try:
        for rid, path in paths.items():
            why = _link_or_refuse(tmp, Path(path), rid, me, force)
            if why:
                refused[rid] = why
            else:
                taken.append(Path(path))
    except BaseException:
        _release(taken, me)
        raise
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
    key = ("hold_many", me["time"], id(taken))
    if taken:
        _beating(key, taken[0])  # one inode for all of them: one touch renews every lock taken here
    try:
        yield refused
    finally:
        _stop_beating(key)
        _release(taken, me)


def _release(paths, me: dict):
    for path in paths:
        with contextlib.suppress(OSError):
            held, _ = holder(path)
            if held is not None and held.get("pid") == me["pid"] and held.get("time") == me["time"]:
                path.unlink()
