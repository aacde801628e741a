"""Descriptor matching: mutual nearest neighbours on L2 (float) or Hamming (packed uint8) distances."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from yolopoint_ros.features.base import Features

# Set bits of every byte value (np.bitwise_count needs numpy 2; ROS Jazzy's Ubuntu ships 1.26).
_BITS_SET = np.unpackbits(np.arange(256, dtype=np.uint8)[:, None], axis=1).sum(axis=1).astype(np.uint8)


@dataclass(frozen=True)
class Matches:
    """Index pairs (index_a[i] in set a matches index_b[i] in set b) and their descriptor distances."""

    index_a: np.ndarray  # int64
    index_b: np.ndarray  # int64
    distances: np.ndarray  # float32, L2 or Hamming bits

    def __len__(self) -> int:
        return len(self.index_a)

    @staticmethod
    def empty() -> Matches:
        return Matches(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32))


def l2_distances(desc_a: np.ndarray, desc_b: np.ndarray) -> np.ndarray:
    """Na×Nb Euclidean distances between float descriptor rows, by one matrix product."""
    a = np.asarray(desc_a, np.float32)
    b = np.asarray(desc_b, np.float32)
    squared = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * (a @ b.T)
    return np.sqrt(np.maximum(squared, 0.0))


def hamming_distances(desc_a: np.ndarray, desc_b: np.ndarray) -> np.ndarray:
    """Na×Nb Hamming distances (bits) between packed uint8 rows, exact, by a ±1 matrix product."""
    bits = 8 * desc_a.shape[1]
    signs_a = np.unpackbits(np.asarray(desc_a, np.uint8), axis=1).astype(np.float32) * 2.0 - 1.0
    signs_b = np.unpackbits(np.asarray(desc_b, np.uint8), axis=1).astype(np.float32) * 2.0 - 1.0
    # Agreeing bits contribute +1, differing ones -1: dot = bits - 2 * hamming.
    return (bits - signs_a @ signs_b.T) * 0.5


def mutual_nearest_neighbours(distances: np.ndarray, max_distance: float, ratio: float = 0.0) -> Matches:
    """Pairs of a dense Na×Nb distance matrix that are each other's nearest neighbour, distance <= max.

    ratio > 0 adds Lowe's test (best < ratio * second best within the row).
    """
    num_a, num_b = distances.shape
    if num_a == 0 or num_b == 0:
        return Matches.empty()
    best_b = np.argmin(distances, axis=1)
    best_a = np.argmin(distances, axis=0)
    rows = np.arange(num_a)
    best = distances[rows, best_b]
    keep = (best_a[best_b] == rows) & (best <= max_distance)
    if ratio > 0.0 and num_b >= 2:
        second = np.partition(distances, 1, axis=1)[:, 1]
        keep &= best < ratio * second
    return Matches(rows[keep].astype(np.int64), best_b[keep].astype(np.int64), best[keep].astype(np.float32))


def binary_mutual_nearest(desc_a: np.ndarray, desc_b: np.ndarray, max_distance: float, ratio: float = 0.0) -> Matches:
    """mutual_nearest_neighbours on the Hamming distances of packed uint8 rows, the same matches: OpenCV's
    popcount gives each row's two nearest and each column's nearest (ties to the lower index, as argmin), about
    half the time of the dense matrix for 2000 ORB descriptors (bench/README.md)."""
    def nearest(query: np.ndarray, train: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        return cv2.batchDistance(np.ascontiguousarray(query, np.uint8), np.ascontiguousarray(train, np.uint8),
                                 cv2.CV_32S, normType=cv2.NORM_HAMMING, K=k, update=0, crosscheck=False)

    k = 2 if len(desc_b) >= 2 else 1
    row_distances, row_nearest = nearest(desc_a, desc_b, k)
    _, column_nearest = nearest(desc_b, desc_a, 1)
    best_b, best, best_a = row_nearest[:, 0], row_distances[:, 0], column_nearest[:, 0]
    rows = np.arange(len(desc_a))
    keep = (best_a[best_b] == rows) & (best <= max_distance)
    if ratio > 0.0 and k == 2:
        keep &= best < ratio * row_distances[:, 1]
    return Matches(rows[keep].astype(np.int64), best_b[keep].astype(np.int64), best[keep].astype(np.float32))


def pair_distances(features_a: Features, features_b: Features, index_a: np.ndarray,
                   index_b: np.ndarray) -> np.ndarray:
    """Descriptor distances of the candidate pairs (index_a[i], index_b[i]) only: Hamming bits or L2."""
    if features_a.binary != features_b.binary:
        raise ValueError("cannot match binary descriptors against float ones (mixed frontends?)")
    desc_a = features_a.descriptors[index_a]
    desc_b = features_b.descriptors[index_b]
    if features_a.binary:
        return _BITS_SET[desc_a ^ desc_b].sum(axis=1, dtype=np.int64).astype(np.float32)
    difference = desc_a.astype(np.float32) - desc_b.astype(np.float32)
    return np.sqrt(np.einsum("ij,ij->i", difference, difference))


def mutual_nearest_pairs(index_a: np.ndarray, index_b: np.ndarray, distances: np.ndarray, max_distance: float,
                         ratio: float = 0.0) -> Matches:
    """Mutual nearest neighbours among candidate pairs only (a sparse distance matrix), e.g. the pairs
    allowed by the stereo epipolar constraint. ratio > 0 adds Lowe's test among each a's candidates."""
    if len(index_a) == 0:
        return Matches.empty()
    best_for_a, second_for_a = _best_two_per_group(index_a, distances)
    best_for_b, _ = _best_two_per_group(index_b, distances)
    is_best_for_b = np.zeros(len(index_a), bool)
    is_best_for_b[best_for_b] = True
    keep = is_best_for_b[best_for_a] & (distances[best_for_a] <= max_distance)
    if ratio > 0.0:
        keep &= (second_for_a < 0) | (distances[best_for_a] < ratio * distances[np.maximum(second_for_a, 0)])
    chosen = best_for_a[keep]
    return Matches(index_a[chosen].astype(np.int64), index_b[chosen].astype(np.int64),
                   distances[chosen].astype(np.float32))


def _best_two_per_group(group: np.ndarray, distances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per distinct value of `group`: the pair index of its smallest distance and of its second (-1: none)."""
    order = np.lexsort((distances, group))
    sorted_group = group[order]
    starts = np.flatnonzero(np.r_[True, sorted_group[1:] != sorted_group[:-1]])
    has_second = np.r_[starts[1:], len(order)] - starts >= 2
    second = np.where(has_second, order[np.minimum(starts + 1, len(order) - 1)], -1)
    return order[starts], second


def descriptor_distances(features_a: Features, features_b: Features) -> np.ndarray:
    """The right distance matrix for the descriptor kind (Hamming for binary, L2 otherwise)."""
    if features_a.binary != features_b.binary:
        raise ValueError("cannot match binary descriptors against float ones (mixed frontends?)")
    if features_a.binary:
        return hamming_distances(features_a.descriptors, features_b.descriptors)
    return l2_distances(features_a.descriptors, features_b.descriptors)


def match_features(features_a: Features, features_b: Features, max_l2_distance: float,
                   max_hamming_distance: float, ratio: float = 0.0,
                   candidates: tuple[np.ndarray, np.ndarray] | None = None) -> Matches:
    """Mutual-NN matches between two feature sets, with the threshold of their descriptor kind.

    candidates (index_a, index_b): only these pairs are compared (sparse); None compares all (dense).
    """
    if len(features_a) == 0 or len(features_b) == 0:
        return Matches.empty()
    max_distance = max_hamming_distance if features_a.binary else max_l2_distance
    if candidates is None and features_a.binary and features_b.binary:
        return binary_mutual_nearest(features_a.descriptors, features_b.descriptors, max_distance, ratio)
    if candidates is None:
        return mutual_nearest_neighbours(descriptor_distances(features_a, features_b), max_distance, ratio)
    index_a, index_b = candidates
    return mutual_nearest_pairs(index_a, index_b, pair_distances(features_a, features_b, index_a, index_b),
                                max_distance, ratio)
