"""Track ids: a keypoint matched to one with an id inherits it, any other gets a fresh id."""

from __future__ import annotations

import numpy as np

from yolopoint_ros.vo.matching import Matches


class TrackIdAssigner:
    """Hands out int32 track ids; ids are never reused, even across resets, so downstream can trust them."""

    def __init__(self) -> None:
        self._next_id = 0

    def assign(self, num_keypoints: int, previous_ids: np.ndarray | None = None,
               matches: Matches | None = None) -> np.ndarray:
        """Ids for the current keypoints; matches.index_a indexes previous_ids, index_b the current ones."""
        ids = np.full(num_keypoints, -1, np.int64)
        if previous_ids is not None and matches is not None and len(matches):
            ids[matches.index_b] = previous_ids[matches.index_a]
        new = ids < 0
        count = int(new.sum())
        ids[new] = np.arange(self._next_id, self._next_id + count)
        self._next_id += count
        return ids.astype(np.int32)
