"""Ctrl-C on a running sweep, taken as a request: what is running finishes and is stored, then the sweep stops.

A terminal's Ctrl-C sends SIGINT to the driver and its fork workers at once. The workers ignore it
(:func:`fpirhc.runs.pool.one_thread_env`); the driver, while it hands out chunks and collects their outcomes
(:func:`fpirhc.runs.pool.dispatch`), holds a :class:`Deferred`: the first SIGINT is only noted (and said, in
one line), so no ``KeyboardInterrupt`` can land between a chunk's outcomes arriving and their being counted.
The dispatch loop sees the note, hands out nothing more, waits for what is in flight and yields it, then
raises ``KeyboardInterrupt`` itself. A second SIGINT raises at once: the chunks in flight are abandoned (their
uncommitted runs are lost, as a killed batch's are; a rerun computes them).

Before (a handler that raised at the first SIGINT): the interrupt could land after a finished chunk had been
taken off the in-flight list and before its outcomes were counted, so the summary said fewer jobs ``ok`` than
the store held (seen once in a warm ``make test``).
"""
from __future__ import annotations

import os
import signal
import threading
from typing import Callable

__all__ = ["Deferred"]


class Deferred:
    """A context in which the first SIGINT sets :attr:`asked` and writes ``say()`` to stderr, and the second
    raises ``KeyboardInterrupt``. Outside the main thread (where no handler can be set) it does nothing and
    :attr:`asked` stays False. Reusable as a generator's context: the handler stays while it is suspended."""

    def __init__(self, say: Callable[[], str]):
        self.say = say
        self.count = 0
        self._previous = None
        self._active = False

    @property
    def asked(self) -> bool:
        return self.count > 0

    def _handler(self, signum, frame):
        self.count += 1
        if self.count > 1:
            raise KeyboardInterrupt
        try:  # a raw write: a buffered stream the main thread was writing to when the signal came would refuse
            os.write(2, (self.say().rstrip("\n") + "\n").encode())
        except Exception:  # noqa: BLE001 - the note is what matters, not its line
            pass

    def __enter__(self) -> "Deferred":
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
            self._active = True
        return self

    def __exit__(self, *exc) -> None:
        if self._active:
            signal.signal(signal.SIGINT, self._previous)
            self._active = False
