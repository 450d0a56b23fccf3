"""Messages buffered by their sim-time stamp, never used in arrival order (pure).

DDS does not order messages of different topics, and a lockstep step needs several of them (the
controller waits for ``map``, ``scheduling`` and ``scenario/step`` of the same ``t_k``). Each
node keeps one :class:`StampBuffer` with a stream per topic: items are stored by their integer
nanosecond stamp, items for steps already done are refused, and a step is taken out whole.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


class StampBuffer:
    """Items of named ``streams`` keyed by stamp [ns]; nothing older than ``floor_ns`` is kept."""

    def __init__(self, streams: Sequence[str]) -> None:
        self._items: dict[str, dict[int, Any]] = {s: {} for s in streams}
        self.floor_ns = -1  # stamps below this belong to steps already done

    def put(self, stream: str, ns: int, item: Any) -> bool:
        """Store ``item`` for step ``ns``; False (dropped) if that step is done already."""
        if ns < self.floor_ns:
            return False
        self._items[stream][ns] = item
        return True

    def has(self, stream: str, ns: int) -> bool:
        return ns in self._items[stream]

    def complete(self, ns: int, streams: Sequence[str] | None = None) -> bool:
        """True when every stream (or each of ``streams``) holds an item for ``ns``."""
        return all(ns in self._items[s] for s in (streams or self._items))

    def pop(self, stream: str, ns: int) -> Any:
        """Take the item of ``stream`` for ``ns`` out (None if absent)."""
        return self._items[stream].pop(ns, None)

    def stamps(self, stream: str) -> list[int]:
        """The stamps ``stream`` holds, ascending."""
        return sorted(self._items[stream])

    def advance(self, floor_ns: int) -> None:
        """Steps before ``floor_ns`` are done: drop what they left and refuse them from now on."""
        self.floor_ns = max(self.floor_ns, floor_ns)
        for items in self._items.values():
            for old in [n for n in items if n < self.floor_ns]:
                del items[old]
