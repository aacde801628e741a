"""Descriptor matching on constructed descriptors: mutual NN, thresholds, ratio test, Hamming, masks, track ids."""

import numpy as np
import pytest

from yolopoint_ros.features.base import Features
from yolopoint_ros.vo.matching import (
    Matches,
    binary_mutual_nearest,
    hamming_distances,
    l2_distances,
    match_features,
    mutual_nearest_neighbours,
)
from yolopoint_ros.vo.tracks import TrackIdAssigner


def unit_rows(rng: np.random.Generator, count: int, dim: int = 64) -> np.ndarray:
    rows = rng.normal(size=(count, dim)).astype(np.float32)
    return rows / np.linalg.norm(rows, axis=1, keepdims=True)


def features(descriptors: np.ndarray, binary: bool = False) -> Features:
    n = len(descriptors)
    return Features(np.zeros((n, 2), np.float32), np.ones(n, np.float32), descriptors,
                    np.zeros((0, 6), np.float32), binary)


def pairs(matches: Matches) -> list[tuple[int, int]]:
    return list(zip(matches.index_a.tolist(), matches.index_b.tolist(), strict=True))


def test_l2_mutual_nn_recovers_a_permutation_of_perturbed_descriptors():
    rng = np.random.default_rng(0)
    a = unit_rows(rng, 300)
    permutation = rng.permutation(300)
    b = a[permutation] + rng.normal(0, 0.02, (300, 64)).astype(np.float32)
    b /= np.linalg.norm(b, axis=1, keepdims=True)

    matches = match_features(features(a), features(b), max_l2_distance=0.7, max_hamming_distance=64)

    assert len(matches) == 300
    np.testing.assert_array_equal(permutation[matches.index_b], matches.index_a)
    np.testing.assert_allclose(matches.distances, np.linalg.norm(a[matches.index_a] - b[matches.index_b], axis=1),
                               atol=1e-5)


def test_l2_distances_equal_the_direct_formula():
    rng = np.random.default_rng(1)
    a, b = unit_rows(rng, 7), unit_rows(rng, 5)
    direct = np.linalg.norm(a[:, None] - b[None], axis=2)
    np.testing.assert_allclose(l2_distances(a, b), direct, atol=1e-5)


def test_distance_threshold_drops_pairs_farther_than_max():
    a = np.array([[1.0, 0.0], [0.0, 1.0]], np.float32)
    # b0 is a0 turned by 20° (L2 distance 0.347), b1 is a1 turned by 45° (L2 distance 0.765).
    b = np.array([[np.cos(np.deg2rad(20)), np.sin(np.deg2rad(20))], [-np.sqrt(0.5), np.sqrt(0.5)]], np.float32)
    distances = l2_distances(a, b)
    assert pairs(mutual_nearest_neighbours(distances, 0.3)) == []
    assert pairs(mutual_nearest_neighbours(distances, 0.7)) == [(0, 0)]
    assert pairs(mutual_nearest_neighbours(distances, 0.8)) == [(0, 0), (1, 1)]


def test_only_mutual_nearest_neighbours_survive():
    # a0 and a1 both have b0 as nearest; b0's nearest is a1, so only (1, 0) is mutual.
    distances = np.array([[0.3, 0.9], [0.1, 0.8]], np.float32)
    matches = mutual_nearest_neighbours(distances, max_distance=1.0)
    assert pairs(matches) == [(1, 0)]


def test_ratio_test_rejects_ambiguous_matches():
    distances = np.array([[0.20, 0.22, 0.9], [0.9, 0.9, 0.1]], np.float32)
    assert len(mutual_nearest_neighbours(distances, 1.0)) == 2
    matches = mutual_nearest_neighbours(distances, 1.0, ratio=0.8)
    assert matches.index_a.tolist() == [1] and matches.index_b.tolist() == [2]


@pytest.mark.parametrize("binary", [False, True])
@pytest.mark.parametrize("ratio", [0.0, 0.8])
def test_sparse_matching_over_all_pairs_equals_dense_matching(binary, ratio):
    rng = np.random.default_rng(5)
    if binary:
        a = rng.integers(0, 256, (60, 32), dtype=np.uint8)
        b = np.vstack([a[:40] ^ (rng.random((40, 32)) < 0.05).astype(np.uint8),
                       rng.integers(0, 256, (30, 32), dtype=np.uint8)])
    else:
        a = unit_rows(rng, 60)
        b = np.vstack([a[:40] + rng.normal(0, 0.05, (40, 64)), unit_rows(rng, 30)]).astype(np.float32)
    fa, fb = features(a, binary), features(b, binary)
    all_a, all_b = (m.ravel() for m in np.meshgrid(np.arange(60), np.arange(70), indexing="ij"))
    dense = match_features(fa, fb, 0.7, 64, ratio)
    sparse = match_features(fa, fb, 0.7, 64, ratio, candidates=(all_a, all_b))
    assert pairs(sparse) == pairs(dense)
    assert len(dense) >= 35
    np.testing.assert_allclose(sparse.distances, dense.distances, atol=1e-4)


def test_candidates_exclude_pairs_before_the_search():
    a = np.array([[1.0, 0.0], [0.0, 1.0]], np.float32)
    b = np.array([[1.0, 0.0], [0.8, 0.6]], np.float32)  # b1 is 0.632 from a0, 0.894 from a1
    assert pairs(match_features(features(a), features(b), 1.0, 64)) == [(0, 0)]
    # Without (0, 0) among the candidates, a0 and b1 become each other's nearest.
    candidates = np.array([0, 1, 1]), np.array([1, 0, 1])
    assert pairs(match_features(features(a), features(b), 1.0, 64, candidates=candidates)) == [(0, 1)]


def test_hamming_distances_equal_bit_counts():
    rng = np.random.default_rng(2)
    a = rng.integers(0, 256, (20, 32), dtype=np.uint8)
    b = rng.integers(0, 256, (30, 32), dtype=np.uint8)
    reference = np.unpackbits(a[:, None, :] ^ b[None, :, :], axis=2).sum(axis=2)
    np.testing.assert_array_equal(hamming_distances(a, b), reference)


@pytest.mark.parametrize(("flipped_bits", "max_distance", "expected"), [(10, 64, 50), (40, 64, 50), (40, 39, 0)])
def test_hamming_matching_keeps_pairs_within_the_bit_threshold(flipped_bits, max_distance, expected):
    rng = np.random.default_rng(3)
    a = rng.integers(0, 256, (50, 32), dtype=np.uint8)
    bits = np.unpackbits(a, axis=1)
    for row in bits:  # flip exactly `flipped_bits` bits of each row
        row[rng.choice(256, flipped_bits, replace=False)] ^= 1
    b = np.packbits(bits, axis=1)
    matches = match_features(features(a, True), features(b, True), max_l2_distance=0.7,
                             max_hamming_distance=max_distance)
    assert len(matches) == expected
    assert np.all(matches.index_a == matches.index_b)
    assert np.all(matches.distances == flipped_bits)


def test_empty_sets_and_mixed_kinds():
    rng = np.random.default_rng(4)
    empty = Features.empty(64)
    assert len(match_features(empty, features(unit_rows(rng, 5)), 0.7, 64)) == 0
    binary = features(rng.integers(0, 256, (5, 32), dtype=np.uint8), True)
    with pytest.raises(ValueError, match="binary"):
        match_features(binary, features(unit_rows(rng, 5)), 0.7, 64)


def test_track_ids_are_inherited_through_matches_and_fresh_otherwise():
    assigner = TrackIdAssigner()
    first = assigner.assign(4)
    assert first.tolist() == [0, 1, 2, 3]
    matches = Matches(np.array([2, 0]), np.array([0, 3]), np.zeros(2, np.float32))
    second = assigner.assign(5, first, matches)
    assert second.tolist() == [2, 4, 5, 0, 6]
    assert second.dtype == np.int32


@pytest.mark.parametrize("ratio", [0.0, 0.8])
def test_binary_mutual_nearest_gives_the_dense_matrix_matches_ties_included(ratio):
    rng = np.random.default_rng(7)
    matched = 0
    for rows, columns, values in ((1, 1, 256), (1, 4, 256), (4, 1, 256), (120, 90, 256), (150, 160, 3)):
        a = rng.integers(0, values, (rows, 32), dtype=np.uint8)  # values 3: few distinct rows, many ties
        b = rng.integers(0, values, (columns, 32), dtype=np.uint8)
        for limit in (40, 256):
            dense = mutual_nearest_neighbours(hamming_distances(a, b), limit, ratio)
            fast = binary_mutual_nearest(a, b, limit, ratio)
            matched += len(dense)
            np.testing.assert_array_equal(fast.index_a, dense.index_a)
            np.testing.assert_array_equal(fast.index_b, dense.index_b)
            np.testing.assert_array_equal(fast.distances, dense.distances)
    assert matched >= 10  # the comparison had matches to compare (16 with the ratio test, more without)
