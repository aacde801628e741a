"""A time-aware tree of rigid transforms (the logic of a TF buffer, without ROS): per edge a time-sorted,
time-bounded history, interpolated lookups chained through the common ancestor. Thread-safe."""

from __future__ import annotations

import bisect
import threading
from dataclasses import dataclass, field

import numpy as np

from yolopoint_ros.errors import ConfigError, ExtrapolationError, InputError, TransformUnavailableError
from yolopoint_ros.geometry import invert_transform, slerp, transform_from_quaternion

DEFAULT_CACHE_S = 10.0  # as tf2's default buffer


def _seconds(stamp_ns: int) -> str:
    return f"{stamp_ns / 1e9:.9f} s"


@dataclass
class _Edge:
    """The transform parent <- child over time: T_parent_child samples, sorted by stamp (one if static)."""

    parent: str
    static: bool
    stamps_ns: list[int] = field(default_factory=list)
    translations: list[np.ndarray] = field(default_factory=list)
    quaternions: list[np.ndarray] = field(default_factory=list)
    first_ns: int = 0  # the earliest stamp ever received, pruned or not

    def insert(self, stamp_ns: int, translation: np.ndarray, q_xyzw: np.ndarray, cache_ns: int) -> None:
        if self.static:
            self.stamps_ns, self.translations, self.quaternions = [stamp_ns], [translation], [q_xyzw]
            return
        self.first_ns = min(self.first_ns, stamp_ns) if self.stamps_ns else stamp_ns
        i = bisect.bisect_left(self.stamps_ns, stamp_ns)
        if i < len(self.stamps_ns) and self.stamps_ns[i] == stamp_ns:  # a repeated stamp replaces its sample
            self.translations[i], self.quaternions[i] = translation, q_xyzw
        else:
            self.stamps_ns.insert(i, stamp_ns)
            self.translations.insert(i, translation)
            self.quaternions.insert(i, q_xyzw)
        # Keep the newest sample at or before (newest - cache), so every stamp in the cache window is answerable.
        horizon_ns = self.stamps_ns[-1] - cache_ns
        drop = max(0, bisect.bisect_right(self.stamps_ns, horizon_ns) - 1)
        if drop:
            del self.stamps_ns[:drop], self.translations[:drop], self.quaternions[:drop]

    def at(self, stamp_ns: int, child: str, what: str) -> np.ndarray:
        """T_parent_child at stamp_ns, interpolated between its two neighbouring samples."""
        if self.static:
            return transform_from_quaternion(self.translations[0], self.quaternions[0])
        oldest_ns, newest_ns = self.stamps_ns[0], self.stamps_ns[-1]
        if not oldest_ns <= stamp_ns <= newest_ns:
            if stamp_ns > newest_ns:
                why = (f"{(stamp_ns - newest_ns) / 1e9:.3f} s newer than the newest transform: "
                       "wait for TF to catch up")
            elif stamp_ns < self.first_ns:
                why = "older than the first transform ever received: TF cannot give it"
            else:
                why = ("older than the oldest transform kept: look up within the cache time of the newest "
                       "transform, or make the cache longer")
            raise ExtrapolationError(
                f"{what}: edge {self.parent} -> {child} holds {_seconds(oldest_ns)} .. {_seconds(newest_ns)} "
                f"(first received {_seconds(self.first_ns)}); the stamp is {why}",
                stamp_ns, oldest_ns, newest_ns, self.first_ns)
        i = bisect.bisect_left(self.stamps_ns, stamp_ns)
        if self.stamps_ns[i] == stamp_ns:
            return transform_from_quaternion(self.translations[i], self.quaternions[i])
        t0, t1 = self.stamps_ns[i - 1], self.stamps_ns[i]
        fraction = (stamp_ns - t0) / (t1 - t0)
        translation = (1.0 - fraction) * self.translations[i - 1] + fraction * self.translations[i]
        return transform_from_quaternion(translation, slerp(self.quaternions[i - 1], self.quaternions[i], fraction))


class TransformTree:
    """Transforms between named frames over time, as a TF buffer holds them.

    Each child frame has one parent (a tree); a child whose parent changes starts a new history. Dynamic
    edges keep `cache_s` seconds before their newest sample; static edges hold at every stamp.
    """

    def __init__(self, cache_s: float = DEFAULT_CACHE_S):
        if not cache_s > 0:
            raise ConfigError(f"cache_s {cache_s}: the TF cache time must be positive seconds")
        self.cache_ns = int(cache_s * 1e9)
        self._edges: dict[str, _Edge] = {}  # child frame -> the edge to its parent
        self._lock = threading.Lock()

    def set_transform(self, parent: str, child: str, stamp_ns: int, translation, q_xyzw,
                      static: bool = False) -> None:
        """Add T_parent_child at stamp_ns: translation (x, y, z) and quaternion (x, y, z, w), normalised here."""
        translation = np.asarray(translation, dtype=float).reshape(3)
        q = np.asarray(q_xyzw, dtype=float).reshape(4)
        norm = float(np.linalg.norm(q))
        if not (np.all(np.isfinite(translation)) and np.isfinite(norm) and norm > 1e-9):
            raise InputError(f"transform {parent} -> {child} at {_seconds(stamp_ns)}: translation "
                             f"{translation.tolist()} / quaternion {q.tolist()} is not finite or has zero norm")
        if parent == child:
            raise InputError(f"transform {parent} -> {child}: a frame cannot be its own parent")
        with self._lock:
            edge = self._edges.get(child)
            if edge is None or edge.parent != parent or edge.static != static:
                edge = self._edges[child] = _Edge(parent, static)
            edge.insert(int(stamp_ns), translation, q / norm, self.cache_ns)

    def knows(self, frame: str) -> bool:
        """Whether some transform has named `frame` (as child or parent)."""
        with self._lock:
            return frame in self._edges or any(edge.parent == frame for edge in self._edges.values())

    def lookup(self, target_frame: str, source_frame: str, stamp_ns: int) -> np.ndarray:
        """4×4 T_target_source at stamp_ns: maps points in source_frame to target_frame.

        Raises TransformUnavailableError when a frame is unknown or the two are not connected, and
        ExtrapolationError when an edge of the chain holds no sample interval around stamp_ns.
        """
        what = f"transform {target_frame} <- {source_frame} at {_seconds(stamp_ns)}"
        if target_frame == source_frame:
            return np.eye(4)
        with self._lock:
            source_chain, target_chain = self._chain(source_frame, what), self._chain(target_frame, what)
            in_target = set(target_chain)
            ancestor = next((frame for frame in source_chain if frame in in_target), None)
            if ancestor is None:
                raise TransformUnavailableError(
                    f"{what}: the frames are not connected ({source_frame} belongs to the tree of "
                    f"{source_chain[-1]}, {target_frame} to that of {target_chain[-1]}): publish the transform "
                    "that joins them")
            T_ancestor_source = self._to_ancestor(source_chain, ancestor, stamp_ns, what)
            T_ancestor_target = self._to_ancestor(target_chain, ancestor, stamp_ns, what)
        return invert_transform(T_ancestor_target) @ T_ancestor_source

    def _chain(self, frame: str, what: str) -> list[str]:
        """frame, its parent, ..., its root."""
        if frame not in self._edges and all(edge.parent != frame for edge in self._edges.values()):
            raise TransformUnavailableError(f"{what}: frame {frame!r} does not exist yet (no transform has "
                                            "named it): check the frame name, or wait for its publisher")
        chain = [frame]
        while chain[-1] in self._edges:
            chain.append(self._edges[chain[-1]].parent)
            if len(chain) > len(self._edges) + 1:
                raise TransformUnavailableError(f"{what}: the transforms form a loop ({' -> '.join(chain)}): "
                                                "a frame must have one parent and no cycle")
        return chain

    def _to_ancestor(self, chain: list[str], ancestor: str, stamp_ns: int, what: str) -> np.ndarray:
        T_ancestor_frame = np.eye(4)
        for child in reversed(chain[: chain.index(ancestor)]):
            T_ancestor_frame = T_ancestor_frame @ self._edges[child].at(stamp_ns, child, what)
        return T_ancestor_frame
