"""TransformTree (the TF buffer's logic): interpolation, chaining through a tree, static edges, errors, bounds."""

import numpy as np
import pytest

from yolopoint_ros.errors import ExtrapolationError, InputError, TransformUnavailableError
from yolopoint_ros.geometry import invert_transform, quaternion_xyzw, rotation_from_quaternion, slerp
from yolopoint_ros.transform_tree import TransformTree

S = 1_000_000_000


def yaw_quaternion(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)])


def yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def random_transform(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    q = rng.normal(size=4)
    return rng.normal(size=3), q / np.linalg.norm(q)


def test_quaternion_round_trip_and_slerp_end_points():
    rng = np.random.default_rng(1)
    for _ in range(20):
        _, q = random_transform(rng)
        R = rotation_from_quaternion(q)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(rotation_from_quaternion(quaternion_xyzw(R)), R, atol=1e-12)
        _, q1 = random_transform(rng)
        np.testing.assert_allclose(rotation_from_quaternion(slerp(q, q1, 0.0)), R, atol=1e-12)
        np.testing.assert_allclose(rotation_from_quaternion(slerp(q, q1, 1.0)), rotation_from_quaternion(q1),
                                   atol=1e-12)
    # q and -q: the short way round, not a full turn
    np.testing.assert_allclose(rotation_from_quaternion(slerp(yaw_quaternion(0.2), -yaw_quaternion(0.6), 0.5)),
                               yaw_matrix(0.4), atol=1e-12)


def test_interpolation_midway_is_exact():
    tree = TransformTree()
    tree.set_transform("odom", "base_link", 10 * S, (0.0, 0.0, 0.0), yaw_quaternion(0.0))
    tree.set_transform("odom", "base_link", 11 * S, (2.0, -4.0, 1.0), yaw_quaternion(1.0))
    T = tree.lookup("odom", "base_link", 10 * S + S // 4)
    np.testing.assert_allclose(T[:3, 3], [0.5, -1.0, 0.25], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], yaw_matrix(0.25), atol=1e-12)  # slerp of a yaw: the angle is linear
    np.testing.assert_allclose(tree.lookup("odom", "base_link", 11 * S)[:3, :3], yaw_matrix(1.0), atol=1e-12)
    # the inverse direction of the same interpolated edge
    np.testing.assert_allclose(tree.lookup("base_link", "odom", 10 * S + S // 4), invert_transform(T), atol=1e-12)


def test_samples_out_of_order_are_sorted_and_a_repeated_stamp_replaces():
    tree = TransformTree()
    for stamp_s, x in ((3, 3.0), (1, 1.0), (2, 99.0), (2, 2.0)):
        tree.set_transform("odom", "base_link", stamp_s * S, (x, 0.0, 0.0), (0, 0, 0, 1))
    for stamp_ns, x in ((S, 1.0), (S + S // 2, 1.5), (2 * S, 2.0), (2 * S + S // 2, 2.5)):
        assert tree.lookup("odom", "base_link", stamp_ns)[0, 3] == pytest.approx(x)


def tree_with_branches(rng: np.random.Generator) -> tuple[TransformTree, dict[str, np.ndarray]]:
    """map -> odom -> base_link -> {camera, lidar}; odom -> wheel. Returns also each T_parent_child at 5 s."""
    tree, at_5s = TransformTree(), {}
    edges = (("map", "odom"), ("odom", "base_link"), ("base_link", "camera"), ("base_link", "lidar"),
             ("odom", "wheel"))
    for parent, child in edges:
        translation, q = random_transform(rng)
        for stamp_s in (4, 6):  # the same sample twice: the interpolation at 5 s is that sample exactly
            tree.set_transform(parent, child, stamp_s * S, translation, q)
        at_5s[child] = np.eye(4)
        at_5s[child][:3, :3], at_5s[child][:3, 3] = rotation_from_quaternion(q), translation
    return tree, at_5s


def test_chaining_through_a_tree_both_directions_and_across_branches():
    tree, T = tree_with_branches(np.random.default_rng(2))
    stamp = 5 * S
    T_map_camera = T["odom"] @ T["base_link"] @ T["camera"]
    np.testing.assert_allclose(tree.lookup("map", "camera", stamp), T_map_camera, atol=1e-12)
    np.testing.assert_allclose(tree.lookup("camera", "map", stamp), invert_transform(T_map_camera), atol=1e-12)
    # across branches: camera and lidar meet at base_link, camera and wheel at odom
    np.testing.assert_allclose(tree.lookup("camera", "lidar", stamp), invert_transform(T["camera"]) @ T["lidar"],
                               atol=1e-12)
    T_wheel_camera = invert_transform(T["wheel"]) @ T["base_link"] @ T["camera"]
    np.testing.assert_allclose(tree.lookup("wheel", "camera", stamp), T_wheel_camera, atol=1e-12)
    for a, b in (("camera", "lidar"), ("wheel", "camera"), ("map", "lidar")):
        np.testing.assert_allclose(tree.lookup(a, b, stamp) @ tree.lookup(b, a, stamp), np.eye(4), atol=1e-12)
    np.testing.assert_array_equal(tree.lookup("camera", "camera", stamp), np.eye(4))


def test_static_edges_hold_at_any_stamp_and_chain_with_dynamic_ones():
    tree = TransformTree(cache_s=1.0)
    tree.set_transform("base_link", "camera", 0, (1.0, 0.0, 2.0), yaw_quaternion(0.5), static=True)
    for stamp in (-10**18, 0, 123 * S, 10**18):
        np.testing.assert_allclose(tree.lookup("base_link", "camera", stamp)[:3, 3], [1.0, 0.0, 2.0])
    tree.set_transform("odom", "base_link", 100 * S, (5.0, 0.0, 0.0), (0, 0, 0, 1))
    tree.set_transform("odom", "base_link", 102 * S, (7.0, 0.0, 0.0), (0, 0, 0, 1))
    np.testing.assert_allclose(tree.lookup("odom", "camera", 101 * S)[:3, 3], [7.0, 0.0, 2.0], atol=1e-12)
    # a newer static message replaces the old transform
    tree.set_transform("base_link", "camera", 0, (0.0, 3.0, 0.0), (0, 0, 0, 1), static=True)
    np.testing.assert_allclose(tree.lookup("odom", "camera", 101 * S)[:3, 3], [6.0, 3.0, 0.0], atol=1e-12)


def test_not_yet_is_not_an_extrapolation():
    tree = TransformTree()
    with pytest.raises(TransformUnavailableError, match="'camera' does not exist yet"):
        tree.lookup("odom", "camera", S)
    tree.set_transform("odom", "base_link", S, (0, 0, 0), (0, 0, 0, 1))
    tree.set_transform("optical", "camera", S, (0, 0, 0), (0, 0, 0, 1))
    with pytest.raises(TransformUnavailableError, match="not connected .*camera belongs to the tree of optical"):
        tree.lookup("odom", "camera", S)
    assert issubclass(TransformUnavailableError, LookupError)
    assert not issubclass(ExtrapolationError, LookupError)


def test_extrapolation_names_the_interval_and_its_direction():
    tree = TransformTree(cache_s=10.0)
    for stamp_s in (20, 21, 22):
        tree.set_transform("odom", "base_link", stamp_s * S, (stamp_s, 0, 0), (0, 0, 0, 1))
    with pytest.raises(ExtrapolationError, match=r"odom -> base_link holds 20\.000000000 s \.\. 22\.000000000 s") \
            as future:
        tree.lookup("odom", "base_link", 22 * S + 1)
    assert future.value.into_future and not future.value.before_first
    assert (future.value.oldest_ns, future.value.newest_ns) == (20 * S, 22 * S)
    with pytest.raises(ExtrapolationError, match="older than the first transform ever received") as past:
        tree.lookup("base_link", "odom", 19 * S)
    assert past.value.before_first and not past.value.into_future


def test_history_is_bounded_by_the_cache_time():
    tree = TransformTree(cache_s=10.0)
    for stamp_s in range(31):
        tree.set_transform("odom", "base_link", stamp_s * S, (stamp_s, 0, 0), (0, 0, 0, 1))
    # the newest (30 s) minus 10 s is still answerable; before it, the samples are gone
    assert tree.lookup("odom", "base_link", 20 * S)[0, 3] == pytest.approx(20.0)
    with pytest.raises(ExtrapolationError, match="older than the oldest transform kept") as pruned:
        tree.lookup("odom", "base_link", 19 * S + S // 2)
    assert pruned.value.oldest_ns == 20 * S and pruned.value.first_ns == 0
    assert not pruned.value.before_first and not pruned.value.into_future
    # a sample that comes late, older than the window, is not kept
    tree.set_transform("odom", "base_link", 5 * S, (5, 0, 0), (0, 0, 0, 1))
    with pytest.raises(ExtrapolationError):
        tree.lookup("odom", "base_link", 5 * S)


def test_bad_transforms_are_refused():
    tree = TransformTree()
    with pytest.raises(InputError, match="not finite or has zero norm"):
        tree.set_transform("odom", "base_link", S, (0, 0, 0), (0, 0, 0, 0))
    with pytest.raises(InputError, match="not finite"):
        tree.set_transform("odom", "base_link", S, (np.nan, 0, 0), (0, 0, 0, 1))
    with pytest.raises(InputError, match="its own parent"):
        tree.set_transform("odom", "odom", S, (0, 0, 0), (0, 0, 0, 1))
    with pytest.raises(TransformUnavailableError):
        tree.lookup("odom", "base_link", S)  # nothing was stored
