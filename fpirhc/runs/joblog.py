"""The job messages of a sweep (logger ``fpirhc.sweep``) and where they go (:func:`job_logging`).

Under Hydra's own launchers (serial, submitit, Slurm) the messages reach Hydra's job logging (console and
``<job dir>/<job name>.log``); under the default pool launcher and in a chunk of jobs a :func:`job_logging`
block sends them to stdout and to each job's log file (:func:`route` switches the file as a chunk goes on).
"""
from __future__ import annotations

import contextlib
import logging
import sys
import threading
from pathlib import Path
from typing import Optional

__all__ = ["PROG", "LOGGER", "CONSOLE_FORMAT", "FILE_FORMAT", "job_logging", "forget_logging", "route", "say"]

PROG = "fpirhc.sweep"
LOGGER = logging.getLogger(PROG)
CONSOLE_FORMAT = f"[{PROG}] %(message)s"
FILE_FORMAT = "[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"

_ACTIVE: dict = {}
_ACTIVE_LOCK = threading.Lock()
_ROUTERS: dict = {}
"""{thread id: the _Router of that thread's job_logging block}."""


class _Router(logging.Handler):
    """A file handler whose file is the current job's log (:func:`route` switches it); files stay open
    while the block lasts, so a chunk of jobs sharing one log file opens it once."""

    def __init__(self, path: Optional[str]):
        super().__init__()
        self.path, self.files = path, {}
        self.setFormatter(logging.Formatter(FILE_FORMAT))

    def emit(self, record):
        if not self.path:
            return
        try:
            f = self.files.get(self.path)
            if f is None:
                Path(self.path).parent.mkdir(parents=True, exist_ok=True)
                f = self.files[self.path] = open(self.path, "a")
            f.write(self.format(record) + "\n")
            if not getattr(record, LAZY, False):
                f.flush()
        except Exception:  # noqa: BLE001 - a log that cannot be written never stops a job
            self.handleError(record)

    def close(self):
        for f in self.files.values():
            with contextlib.suppress(OSError):
                f.close()
        self.files = {}
        super().close()


class _Console(logging.StreamHandler):
    """The console handler: it writes to the ``sys.stdout`` of the moment, not the one of its block's start (a
    long block outlives a redirect of stdout: a capture, a caller's ``redirect_stdout``)."""

    def __init__(self):
        super().__init__(sys.stdout)

    @property
    def stream(self):
        return sys.stdout

    @stream.setter
    def stream(self, value):
        pass

    def flush(self):
        if not getattr(self, "_lazy", False):
            super().flush()

    def emit(self, record):
        self._lazy = getattr(record, LAZY, False)  # StreamHandler.emit flushes after each record
        try:
            super().emit(record)
        finally:
            self._lazy = False


def _restore(saved: tuple) -> None:
    LOGGER.propagate = saved[0]
    LOGGER.setLevel(saved[1])


def forget_logging() -> None:
    """In a forked worker: drop the handlers and blocks inherited from the driver (they would print twice)."""
    with _ACTIVE_LOCK:
        for h in list(LOGGER.handlers):
            LOGGER.removeHandler(h)
        if "saved" in _ACTIVE:
            _restore(_ACTIVE["saved"])
        _ACTIVE.clear()
        _ROUTERS.clear()


def route(spec) -> None:
    """Send this thread's job messages to ``spec.log_file`` from now on (inside a :func:`job_logging` block)."""
    r = _ROUTERS.get(threading.get_ident())
    if r is not None and spec.log_file:
        r.path = spec.log_file


@contextlib.contextmanager
def job_logging(log_file: Optional[str] = None, console=True):
    """Route ``fpirhc.sweep`` messages to stdout (``[fpirhc.sweep] msg``) and ``log_file`` while inside.

    The logger stops propagating meanwhile (the launching process's root logger is Hydra's, with its own
    ``[HYDRA]`` format); everything is restored on exit. The handlers take only this thread's records, so
    jobs running in threads (``backend=threading``) each keep their own log. A chunk of jobs switches the
    file to each job's own log as it goes (:func:`route`).
    """
    me = threading.get_ident()
    outer = _ROUTERS.get(me)
    if outer is not None and outer not in LOGGER.handlers:  # its handlers were removed from outside: not a block
        _ROUTERS.pop(me, None)
        outer = None
    if outer is not None:  # nested in this thread's block: only the file changes, for the inner block
        saved = outer.path
        outer.path = log_file
        try:
            yield LOGGER
        finally:
            outer.path = saved
        return
    handlers = []
    if console:
        h = _Console()
        h.setFormatter(logging.Formatter(CONSOLE_FORMAT))
        handlers.append(h)
    router = _Router(log_file)
    handlers.append(router)
    with _ACTIVE_LOCK:
        if not _ACTIVE:
            _ACTIVE["saved"] = LOGGER.propagate, LOGGER.level
            LOGGER.propagate = False
            LOGGER.setLevel(logging.INFO)  # setLevel, not .level: it clears the loggers' isEnabledFor caches
        _ACTIVE["n"] = _ACTIVE.get("n", 0) + 1
        for h in handlers:
            h.addFilter(lambda record: record.thread == me)
            LOGGER.addHandler(h)
        _ROUTERS[me] = router
    try:
        yield LOGGER
    finally:
        with _ACTIVE_LOCK:
            for h in handlers:
                LOGGER.removeHandler(h)
                with contextlib.suppress(Exception):
                    h.flush()
                    h.close()
            _ROUTERS.pop(me, None)
            _ACTIVE["n"] -= 1
            if not _ACTIVE["n"]:
                _restore(_ACTIVE.pop("saved"))
                _ACTIVE.clear()


LAZY = "fpirhc_lazy"
"""A record attribute: the pool launcher's handlers write it without a flush (a cached job's line: thousands of
them in a cached rerun; they are flushed with the next line that is, and when the block ends)."""


def say(msg: str, *args, level=logging.INFO, flush: bool = True):
    """Log ``msg`` to the job messages; ``flush=False``: the pool launcher's handlers need not flush it at once."""
    LOGGER.log(level, msg, *args, **({} if flush else {"extra": {LAZY: True}}))
