"""What the tracking MPC computed for its reference, kept while it is handed the same one.

A chunk is the flat reference, the feedforward and the LTV linearization on the
controller's time grid for steps ``i0 .. i0 + n`` (plus the horizon). It is keyed by the
reference itself: the cache holds the object (so its identity cannot be reused by another
while cached) and accepts an equal one (``==``: references are values, see
``offboard.missions.Reference``). A caller that passes a fresh but equal reference every
step therefore reuses the chunk, and a different reference never gets the old target.

The heading construction of the flatness map (``x`` or ``y``, see offboard.flatness) is
remembered per reference the same way, so that later chunks of a reference, or a return to
it, keep the construction its first chunk chose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from offboard.flatness import FlatRef
from offboard.missions import Reference

MAX_REMEMBERED = 16  # references whose construction is remembered (oldest forgotten first)


@dataclass(frozen=True)
class Chunk:
    i0: int  # first step index (t = i * period)
    n: int  # steps covered after i0 (the arrays hold n + horizon + 1 samples)
    fr: FlatRef
    ff: np.ndarray  # (n + N + 1, 4) feedforward inputs
    Ad: np.ndarray  # (n + N + 1, 12, 12)
    Bd: np.ndarray  # (n + N + 1, 12, 4)

    def covers(self, i: int) -> bool:
        return self.i0 <= i <= self.i0 + self.n


def _same(a: Reference, b: Reference | None) -> bool:
    return a is b or (b is not None and a == b)


class ReferenceCache:
    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        self._ref: Reference | None = None
        self._chunk: Chunk | None = None
        self._constructions: list[tuple[Reference, str]] = []

    def lookup(self, ref: Reference, i: int) -> Chunk | None:
        """The chunk for ``ref`` covering step ``i``, if there is one."""
        c = self._chunk
        if c is None or not c.covers(i) or not _same(ref, self._ref):
            return None
        return c

    def store(self, ref: Reference, chunk: Chunk) -> None:
        self._ref, self._chunk = ref, chunk

    def construction(self, ref: Reference) -> str | None:
        for r, cons in self._constructions:
            if _same(ref, r):
                return cons
        return None

    def remember_construction(self, ref: Reference, cons: str) -> None:
        self._constructions = [(r, c) for r, c in self._constructions if not _same(ref, r)]
        self._constructions.append((ref, cons))
        del self._constructions[:-MAX_REMEMBERED]
