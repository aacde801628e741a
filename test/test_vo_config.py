"""VOConfig validation: every bad value is refused with a ConfigError naming the field."""

import pytest

from yolopoint_ros.errors import ConfigError
from yolopoint_ros.vo.config import VOConfig


def test_defaults_are_valid_and_follow_superpoint():
    config = VOConfig()
    assert config.mode == "stereo" and config.max_l2_distance == 0.7 and config.box_source == "model"


@pytest.mark.parametrize(("field", "value"), [
    ("mode", "trinocular"), ("box_source", "lidar"), ("scale_source", "imu"), ("essential_method", "lmeds"),
    ("lost_motion", "teleport"), ("dynamic_classes", "Car"), ("box_margin_px", -1.0),
    ("max_acceleration_mps2", -1.0),
    ("max_l2_distance", 0.0), ("max_l2_distance", float("nan")), ("max_hamming_distance", 0),
    ("ratio_test", 1.0), ("epipolar_tolerance_px", 25.0), ("min_disparity_px", 0.0),
    ("max_disparity_px", 0.5), ("pnp_iterations", 5), ("pnp_iterations", 200.0), ("pnp_confidence", 1.0),
    ("pnp_refine", 1), ("min_inliers", 3), ("lost_inliers", 40), ("lost_covariance_scale", 0.5),
    ("mono_camera_height_m", 0.0), ("mono_camera_height_m", -1.65), ("mono_camera_height_m", 150.0),
    ("mono_camera_height_m", float("inf")), ("mono_ground_gain", 0.0), ("mono_ground_gain", 1.5),
])
def test_bad_values_are_refused_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=rf"VOConfig\.{field}="):
        VOConfig(**{field: value})


def test_dynamic_classes_list_becomes_a_tuple():
    assert VOConfig(dynamic_classes=["Car"]).dynamic_classes == ("Car",)


def test_the_camera_height_scale_source_is_a_mono_choice_with_kittis_height():
    config = VOConfig(mode="mono", scale_source="camera_height")
    assert config.mono_camera_height_m == 1.65 and 0 < config.mono_ground_gain <= 1
    assert VOConfig().scale_source == "map"
