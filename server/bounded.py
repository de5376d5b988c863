"""A dictionary with a size cap for state kept per client-chosen key (a stream's sender id, a refusal
reason): a client that invents a new key per message cannot grow the server's memory."""

from __future__ import annotations

from collections import OrderedDict
from typing import Generic, TypeVar

K = TypeVar("K")
V = TypeVar("V")
D = TypeVar("D")


class LRU(Generic[K, V]):
    """At most ``cap`` entries; setting a new key beyond it forgets the least recently set one.

    Reads (:meth:`get`) do not reorder, so a thread that only reads never mutates the order; writes
    come from one thread at a time (the caller's contract) and each is one atomic C call under the GIL.
    """

    def __init__(self, cap: int) -> None:
        if cap < 1:
            raise ValueError(f"cap must be >= 1, got {cap}")
        self.cap = cap
        self._d: OrderedDict[K, V] = OrderedDict()
        self.evicted = 0

    def get(self, key: K, default: D) -> V | D:
        """The value of ``key``, else ``default`` (the order is left as it is)."""
        return self._d.get(key, default)

    def set(self, key: K, value: V) -> None:
        """Set ``key`` (now the most recent), forgetting the least recently set one beyond ``cap``."""
        d = self._d
        if key in d:
            d.move_to_end(key)
        d[key] = value
        while len(d) > self.cap:
            d.popitem(last=False)
            self.evicted += 1

    def __len__(self) -> int:
        return len(self._d)

    def __contains__(self, key: object) -> bool:
        return key in self._d
