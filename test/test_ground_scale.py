"""The camera-height scale's ground plane and filter on known points: the road under the camera is found among
sidewalk, facade and mismatched points, also by a pitched camera that knows its mounting, too few ground points give
no plane, and the filter moves in log scale."""

import numpy as np

from yolopoint_ros.geometry import R_BODY_OPTICAL
from yolopoint_ros.vo.ground_scale import GroundScale, down_axis_of_mounting, fit_ground_plane


def street_points(height: float, rng: np.random.Generator) -> np.ndarray:
    """Camera frame (y down), the map's unit: 20 road points 4-25 m ahead at `height` (1 % depth noise), 6 on a
    sidewalk 7 % higher, 30 on facades, 5 mismatches below the road."""
    def along(n, x, y):
        z = rng.uniform(4.0, 25.0, n) * height / 1.65
        return np.stack([x, y, z], axis=1) * (1 + rng.normal(0, 0.01, (n, 1)))
    road = along(20, rng.uniform(-3, 3, 20) * height / 1.65, np.full(20, height))
    sidewalk = along(6, rng.uniform(4, 6, 6) * height / 1.65, np.full(6, 0.93 * height))
    facade = along(30, np.full(30, 7.0 * height / 1.65), rng.uniform(-5, 1.5, 30) * height / 1.65)
    wrong = along(5, rng.uniform(-2, 2, 5), rng.uniform(1.3, 2.0, 5) * height)
    return np.concatenate([road, sidewalk, facade, wrong, np.full((3, 3), np.nan)])


def test_the_road_under_the_camera_is_found_among_sidewalk_facade_and_wrong_points():
    rng = np.random.default_rng(3)
    for height in (0.4, 1.65, 7.0):
        plane = fit_ground_plane(street_points(height, rng))
        assert plane is not None and abs(plane.distance / height - 1) < 0.01
        assert 15 <= plane.inliers <= 22


def pitched_down(degrees: float) -> np.ndarray:
    """Columns: the axes of a camera pitched down by `degrees`, in the frame of a level one (y down, z forward)."""
    a = np.radians(degrees)
    return np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]]).T


def test_a_pitched_camera_finds_the_road_along_the_normal_its_mounting_gives():
    rng = np.random.default_rng(6)
    level = street_points(1.65, rng)
    for pitch in (-5.0, 4.0, 12.0):
        R_level_cam = pitched_down(pitch)
        points_cam = level @ R_level_cam  # each row: R_level_cam^T @ point
        T_base_cam = np.eye(4)
        T_base_cam[:3, :3] = R_BODY_OPTICAL @ R_level_cam  # base_link: x forward, z up, the ground's normal
        down = down_axis_of_mounting(T_base_cam)
        assert np.allclose(down, [0.0, np.cos(np.radians(pitch)), np.sin(np.radians(pitch))])
        plane = fit_ground_plane(points_cam, down)
        assert plane is not None and abs(plane.distance / 1.65 - 1) < 0.01
        # Taken as level, the same camera measures the road's points at other heights: no plane, or a wrong one.
        as_level = fit_ground_plane(points_cam)
        assert as_level is None or abs(as_level.distance / 1.65 - 1) > 0.05


def test_too_few_ground_points_give_no_plane():
    rng = np.random.default_rng(4)
    points = street_points(1.0, rng)
    assert fit_ground_plane(points[:7]) is None  # 7 road points
    assert fit_ground_plane(points[20:]) is None  # no road: sidewalk, facades, mismatches


def test_the_filter_takes_the_first_planes_then_moves_by_its_gain_in_log_scale():
    rng = np.random.default_rng(5)
    ground = GroundScale(1.65, 0.1)
    assert ground.scale == 1.0
    ground.update(street_points(0.5, rng))
    assert abs(ground.scale / 3.3 - 1) < 0.01  # the first plane is taken as it is
    for _ in range(200):  # the map's unit halves: the scale follows, geometrically
        ground.update(street_points(0.25, rng))
    assert abs(ground.scale / 6.6 - 1) < 0.01
    before = ground.scale
    ground.update(street_points(0.25 / np.e, rng))
    assert abs(np.log(ground.scale / before) - 0.1) < 0.01
    assert ground.update(np.full((5, 3), np.nan)) is None and ground.measurements == 202
    ground.restart()  # the map's scale restarted: its next plane is taken as it is, as the first one
    assert abs(np.log(ground.scale / before) - 0.1) < 0.01  # kept until then
    ground.update(street_points(2.0, rng))
    assert abs(ground.scale / 0.825 - 1) < 0.01 and ground.measurements == 1
    ground.reset()
    assert ground.scale == 1.0 and ground.measurements == 0
