"""Pairs left and right images that carry exactly the same stamp, keeping a bounded queue per side."""

from __future__ import annotations

from collections import OrderedDict
from typing import Generic, TypeVar

Msg = TypeVar("Msg")


class StereoPairer(Generic[Msg]):
    """Feed left and right messages in arrival order; `add` returns (left, right) once both of a stamp arrived.

    Entries older than a completed pair can no longer pair (cameras stamp in order) and are dropped, as is
    the oldest entry of a side whose queue is full; `unpaired` counts both.
    """

    def __init__(self, queue_size: int):
        self.queue_size = queue_size
        self._waiting: dict[str, OrderedDict[int, Msg]] = {"left": OrderedDict(), "right": OrderedDict()}
        self.unpaired = 0

    def add(self, side: str, stamp_ns: int, msg: Msg) -> tuple[Msg, Msg] | None:
        other_side = "right" if side == "left" else "left"
        partner = self._waiting[other_side].pop(stamp_ns, None)
        if partner is None:
            own = self._waiting[side]
            own[stamp_ns] = msg
            while len(own) > self.queue_size:
                own.popitem(last=False)
                self.unpaired += 1
            return None
        for queue in self._waiting.values():
            for stale in [s for s in queue if s < stamp_ns]:
                del queue[stale]
                self.unpaired += 1
        return (msg, partner) if side == "left" else (partner, msg)

    def clear(self) -> None:
        for queue in self._waiting.values():
            queue.clear()
