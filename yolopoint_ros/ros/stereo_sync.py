"""Pairs left and right images by stamp, exactly or within a maximum interval, keeping a bounded queue per side."""

from __future__ import annotations

from collections import OrderedDict
from typing import Generic, TypeVar

Msg = TypeVar("Msg")


class StereoPairer(Generic[Msg]):
    """Feed left and right messages in arrival order; `add` returns (left, right) once a pair is complete.

    With max_interval_ns = 0 a pair needs identical stamps (a hardware-synchronised stereo camera). Otherwise
    a new image pairs with the waiting image of the other side whose stamp is closest to its own, if the two
    are at most max_interval_ns apart (two free-running cameras; keep the interval under half the frame period,
    so that each image has one candidate). Entries older than a completed pair can no longer pair (cameras
    stamp in order) and are dropped, as is the oldest entry of a side whose queue is full; `unpaired` counts
    both.
    """

    def __init__(self, queue_size: int, max_interval_ns: int = 0):
        self.queue_size = queue_size
        self.max_interval_ns = max_interval_ns
        self._waiting: dict[str, OrderedDict[int, Msg]] = {"left": OrderedDict(), "right": OrderedDict()}
        self.unpaired = 0

    def add(self, side: str, stamp_ns: int, msg: Msg) -> tuple[Msg, Msg] | None:
        other_side = "right" if side == "left" else "left"
        partner_stamp = self._partner(self._waiting[other_side], stamp_ns)
        if partner_stamp is None:
            own = self._waiting[side]
            own[stamp_ns] = msg
            while len(own) > self.queue_size:
                own.popitem(last=False)
                self.unpaired += 1
            return None
        partner = self._waiting[other_side].pop(partner_stamp)
        for queue, paired_stamp in ((self._waiting[side], stamp_ns), (self._waiting[other_side], partner_stamp)):
            for stale in [s for s in queue if s < paired_stamp]:
                del queue[stale]
                self.unpaired += 1
        return (msg, partner) if side == "left" else (partner, msg)

    def _partner(self, candidates: OrderedDict[int, Msg], stamp_ns: int) -> int | None:
        if self.max_interval_ns == 0:
            return stamp_ns if stamp_ns in candidates else None
        best = min(candidates, key=lambda s: abs(s - stamp_ns), default=None)
        return best if best is not None and abs(best - stamp_ns) <= self.max_interval_ns else None

    def clear(self) -> None:
        for queue in self._waiting.values():
            queue.clear()
