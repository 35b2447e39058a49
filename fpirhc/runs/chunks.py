"""Cutting a stream of jobs into chunks sized to their cost (:class:`Chunker`; the pool, :mod:`fpirhc.runs.pool`,
hands each chunk to a worker as one task, committed as one batch)."""
from __future__ import annotations

from typing import Callable, Iterator, Optional

__all__ = ["Chunker", "CHUNK_SECONDS", "MAX_CHUNK"]

CHUNK_SECONDS = 1.0
"""Target compute per chunk (s). Each chunk costs a worker a commit and the next chunk's checks (~50 ms on a
2-core EPYC): sweeps of 3,000-4,000 fig9 jobs of T = 0.3 s were 0.025 more efficient end to end at 1 s than at
0.5 s (median of 8 alternating pairs, 7 better). Longer would cost a Ctrl-C's wait (it finishes the chunks in flight, two a worker)."""
MAX_CHUNK = 128
"""Most jobs in one chunk."""


class Chunker:
    """Cuts a stream of jobs into chunks of about :data:`CHUNK_SECONDS` of compute each.

    ``estimate(spec)``: seconds the job took before (from the store), or None; ``observe(seconds, n)`` after a
    chunk of ``n`` jobs took that long. Until a cost is known, chunks hold one job each (the first chunks
    measure it); with ``remaining`` known, a chunk is never more than a share of what is left, so the
    workers finish together.
    """

    def __init__(self, workers: int, remaining: Optional[int] = None, estimate: Optional[Callable] = None):
        self.workers, self.remaining, self.estimate = max(1, workers), remaining, estimate
        self.mean: Optional[float] = None
        self._n = 0
        self._secs = 0.0

    def observe(self, seconds: float, n: int):
        if n > 0:
            self._n += n
            self._secs += max(seconds, 0.0)
            self.mean = self._secs / self._n

    def size(self) -> int:
        if self.mean is None:
            return 1
        k = int(CHUNK_SECONDS / max(self.mean, 1e-4))
        if self.remaining is not None:
            k = min(k, max(1, self.remaining // (2 * self.workers)))
        return max(1, min(MAX_CHUNK, k))

    def chunks(self, jobs: Iterator) -> Iterator[list]:
        """Chunks of ``jobs`` (a job with an estimate above the target goes alone)."""
        it = iter(jobs)
        while True:
            k = self.size()
            chunk = []
            for s in it:
                chunk.append(s)
                est = self.estimate(s) if self.estimate is not None else None
                if len(chunk) >= k or (est is not None and est >= CHUNK_SECONDS):
                    break
            if not chunk:
                return
            if self.remaining is not None:
                self.remaining -= len(chunk)
            yield chunk
