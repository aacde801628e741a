"""Message <-> numpy conversions: image round trips with padded rows, PointCloud2 tables, camera, REP-103."""

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from std_msgs.msg import Header

from yolopoint_ros.errors import InputError
from yolopoint_ros.geometry import quaternion_xyzw, rotation_vector
from yolopoint_ros.ros.conversions import (
    camera_from_info,
    compressed_to_numpy,
    copy_header,
    image_to_numpy,
    numpy_to_image,
    pointcloud2_to_structured,
    pose_from_matrix,
    structured_to_pointcloud2,
    transform_from_matrix,
)
from yolopoint_ros.ros.frames import R_BODY_OPTICAL, base_motion, mount_transform, rotate_covariance

CHANNELS = {"mono8": 1, "bgr8": 3, "rgb8": 3}


def padded_image_msg(pixels: np.ndarray, encoding: str, padding: int) -> Image:
    """An Image whose rows carry `padding` junk bytes after the pixels, as some drivers publish."""
    height, width = pixels.shape[:2]
    row_bytes = width * CHANNELS[encoding]
    rows = np.full((height, row_bytes + padding), 0xAB, np.uint8)
    rows[:, :row_bytes] = pixels.reshape(height, row_bytes)
    return Image(height=height, width=width, encoding=encoding, step=row_bytes + padding, data=rows.tobytes())


@settings(max_examples=60, deadline=None)
@given(height=st.integers(1, 40), width=st.integers(1, 40), encoding=st.sampled_from(sorted(CHANNELS)),
       padding=st.integers(0, 9), seed=st.integers(0, 2**31))
def test_image_to_numpy_honours_step_and_encoding(height, width, encoding, padding, seed):
    shape = (height, width) if encoding == "mono8" else (height, width, 3)
    pixels = np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)
    image = image_to_numpy(padded_image_msg(pixels, encoding, padding))
    expected = pixels[:, :, ::-1] if encoding == "rgb8" else pixels
    assert image.dtype == np.uint8 and image.flags.c_contiguous
    np.testing.assert_array_equal(image, expected)


@settings(max_examples=40, deadline=None)
@given(height=st.integers(1, 30), width=st.integers(1, 30), encoding=st.sampled_from(sorted(CHANNELS)),
       seed=st.integers(0, 2**31))
def test_numpy_to_image_round_trips(height, width, encoding, seed):
    shape = (height, width) if encoding == "mono8" else (height, width, 3)
    pixels = np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)
    header = Header(frame_id="cam")
    header.stamp.sec, header.stamp.nanosec = 12, 345
    msg = numpy_to_image(pixels, header, encoding)
    assert msg.step == width * CHANNELS[encoding] and msg.header.frame_id == "cam"
    back = image_to_numpy(msg)
    # image_to_numpy hands BGR: an rgb8 message's channels come back reversed.
    np.testing.assert_array_equal(back, pixels[:, :, ::-1] if encoding == "rgb8" else pixels)


def test_unpadded_mono_image_is_a_view_of_the_message_buffer():
    msg = numpy_to_image(np.zeros((4, 6), np.uint8), encoding="mono8")
    image = image_to_numpy(msg)
    assert not image.flags.owndata


@pytest.mark.parametrize("encoding", ["yuv422", "bayer_rggb8", "32FC1", ""])
def test_unsupported_encodings_are_refused_naming_the_supported_ones(encoding):
    msg = Image(height=2, width=2, encoding=encoding, step=8, data=bytes(16))
    with pytest.raises(InputError, match=f"encoding {encoding!r} is not supported: publish one of .*bgra8.*mono16"):
        image_to_numpy(msg)


@pytest.mark.parametrize(("encoding", "channels", "order"), [
    ("8UC1", 1, [0]), ("8UC3", 3, [0, 1, 2]), ("bgra8", 4, [0, 1, 2]), ("8UC4", 4, [0, 1, 2]),
    ("rgba8", 4, [2, 1, 0])])
def test_alpha_and_generic_8bit_encodings_become_mono_or_bgr(encoding, channels, order):
    pixels = np.random.default_rng(1).integers(0, 256, (5, 7, channels), dtype=np.uint8)
    msg = Image(height=5, width=7, encoding=encoding, step=7 * channels + 3,
                data=np.pad(pixels.reshape(5, -1), ((0, 0), (0, 3))).tobytes())
    image = image_to_numpy(msg)
    expected = pixels[:, :, 0] if channels == 1 else pixels[:, :, order]
    assert image.flags.c_contiguous
    np.testing.assert_array_equal(image, expected)


@pytest.mark.parametrize("encoding", ["mono16", "16UC1"])
def test_16bit_mono_is_stretched_to_8bit_over_its_own_range_in_either_byte_order(encoding):
    ramp = np.tile(np.linspace(100, 4000, 64).astype(np.uint16), (8, 1))  # a 12-bit sensor
    little = image_to_numpy(Image(height=8, width=64, encoding=encoding, step=128, data=ramp.astype("<u2").tobytes()))
    big = image_to_numpy(Image(height=8, width=64, encoding=encoding, step=128, is_bigendian=1,
                               data=ramp.astype(">u2").tobytes()))
    assert little.dtype == np.uint8 and little.shape == (8, 64)
    np.testing.assert_array_equal(little, big)
    assert little[0, 0] == 0 and little[0, -1] == 255 and np.all(np.diff(little[0].astype(int)) >= 0)
    flat = image_to_numpy(Image(height=2, width=2, encoding=encoding, step=4, data=bytes(8)))
    assert np.all(flat == 0)  # a constant image stays constant, no division by zero


def test_compressed_png_decodes_exactly_and_jpeg_within_its_loss():
    rng = np.random.default_rng(2)
    gray = cv2.resize(rng.integers(0, 256, (6, 8), dtype=np.uint8), (64, 48), interpolation=cv2.INTER_CUBIC)
    colour = cv2.merge([gray, 255 - gray, gray // 2])
    png = CompressedImage(format="mono8; png compressed ", data=cv2.imencode(".png", gray)[1].tobytes())
    np.testing.assert_array_equal(compressed_to_numpy(png), gray)
    jpeg = CompressedImage(format="bgr8; jpeg compressed bgr8",
                           data=cv2.imencode(".jpg", colour, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes())
    decoded = compressed_to_numpy(jpeg)
    assert decoded.shape == (48, 64, 3)
    assert np.abs(decoded.astype(int) - colour).mean() < 4.0  # measured 2.8 grey levels at quality 95
    bgra = cv2.merge([gray, gray, gray, np.full_like(gray, 255)])
    png_alpha = CompressedImage(format="bgra8; png compressed bgra8", data=cv2.imencode(".png", bgra)[1].tobytes())
    np.testing.assert_array_equal(compressed_to_numpy(png_alpha), bgra[:, :, :3])


def test_undecodable_compressed_images_are_refused_with_the_fix():
    with pytest.raises(InputError, match="could not be decoded: publish JPEG or PNG"):
        compressed_to_numpy(CompressedImage(format="jpeg", data=b"not a jpeg"))
    with pytest.raises(InputError, match="could not be decoded"):
        compressed_to_numpy(CompressedImage(format="jpeg", data=b""))
    with pytest.raises(InputError, match="depth image"):
        compressed_to_numpy(CompressedImage(format="16UC1; compressedDepth png", data=b"x"))


def test_bad_image_geometry_is_refused():
    with pytest.raises(InputError, match="empty"):
        image_to_numpy(Image(height=0, width=5, encoding="mono8", step=5, data=b""))
    with pytest.raises(InputError, match="truncated"):
        image_to_numpy(Image(height=2, width=5, encoding="mono8", step=5, data=bytes(9)))
    with pytest.raises(InputError, match="step 4 is smaller"):
        image_to_numpy(Image(height=2, width=5, encoding="mono8", step=4, data=bytes(8)))
    with pytest.raises(InputError, match="uint8"):
        numpy_to_image(np.zeros((3, 3), np.float32), encoding="mono8")


@settings(max_examples=30, deadline=None)
@given(n=st.integers(0, 50), descriptor_dim=st.integers(2, 70), seed=st.integers(0, 2**31))
def test_pointcloud2_round_trips_a_structured_array(n, descriptor_dim, seed):
    rng = np.random.default_rng(seed)
    dtype = np.dtype([("u", "<f4"), ("flag", "u1"), ("id", "<i4"), ("d", "<f8"), ("desc", "<f4", (descriptor_dim,))])
    points = np.zeros(n, dtype)
    points["u"] = rng.normal(size=n)
    points["flag"] = rng.integers(0, 255, n)
    points["id"] = rng.integers(-1000, 1000, n)
    points["d"] = rng.normal(size=n)
    points["desc"] = rng.normal(size=(n, descriptor_dim))
    msg = structured_to_pointcloud2(points)
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, n, dtype.itemsize, dtype.itemsize * n)
    assert msg.is_dense
    assert [f.count for f in msg.fields] == [1, 1, 1, 1, descriptor_dim]
    back = pointcloud2_to_structured(msg)
    for name in dtype.names:
        np.testing.assert_array_equal(back[name], points[name])


def test_pointcloud2_reader_skips_row_padding_and_reports_nan_as_not_dense():
    points = np.zeros(3, [("x", "<f4"), ("y", "<f4")])
    points["x"] = [1.0, np.nan, 3.0]
    msg = structured_to_pointcloud2(points)
    assert not msg.is_dense
    # Re-shape as 3 rows of 1 point each with 4 padding bytes per row.
    rows = np.zeros((3, 12), np.uint8)
    rows[:, :8] = np.frombuffer(bytes(msg.data), np.uint8).reshape(3, 8)
    msg.height, msg.width, msg.row_step, msg.data = 3, 1, 12, rows.tobytes()
    back = pointcloud2_to_structured(msg)
    np.testing.assert_array_equal(back["x"], points["x"])


def stereo_infos(fx=718.856, baseline=0.537, width=1241, height=376):
    left, right = CameraInfo(width=width, height=height), CameraInfo(width=width, height=height)
    P = np.array([[fx, 0, 607.19, 0], [0, fx, 185.22, 0], [0, 0, 1, 0]], float)
    left.p = P.reshape(-1).tolist()
    P[0, 3] = -fx * baseline
    right.p = P.reshape(-1).tolist()
    return left, right


def test_camera_from_info_reads_p_and_the_stereo_baseline():
    left, right = stereo_infos()
    camera = camera_from_info(left, right)
    assert camera.fx == pytest.approx(718.856) and camera.cy == pytest.approx(185.22)
    assert camera.baseline_m == pytest.approx(0.537) and (camera.width, camera.height) == (1241, 376)
    mono = CameraInfo(width=64, height=48, k=[100.0, 0, 32, 0, 100.0, 24, 0, 0, 1])
    assert camera_from_info(mono).cx == 32 and not camera_from_info(mono).is_stereo


def test_stereo_baseline_parameter_stands_in_for_a_missing_tx_only():
    left, right = stereo_infos()
    right.p = left.p  # each camera calibrated alone: no Tx
    assert camera_from_info(left, right, baseline_m=0.12).baseline_m == pytest.approx(0.12)
    _, calibrated = stereo_infos()
    assert camera_from_info(left, calibrated, baseline_m=0.12).baseline_m == pytest.approx(0.537)  # Tx wins
    with pytest.raises(InputError, match="stereo_baseline_m"):
        camera_from_info(left, right)


def test_camera_from_info_refuses_unusable_calibrations():
    left, right = stereo_infos()
    right.p = left.p
    with pytest.raises(InputError, match="baseline"):
        camera_from_info(left, right)
    with pytest.raises(InputError, match="intrinsics"):
        camera_from_info(CameraInfo(width=64, height=48))
    left.p = [float("nan")] * 12
    with pytest.raises(InputError, match="intrinsics"):
        camera_from_info(left)


@pytest.mark.parametrize(("row", "col", "offset"), [(0, 2, 3.5), (1, 2, 1.0), (0, 0, 2.0)])
def test_camera_from_info_refuses_a_pair_not_rectified_to_one_plane(row, col, offset):
    left, right = stereo_infos()
    P_right = np.array(right.p).reshape(3, 4)
    P_right[row, col] += offset  # a right cx (disparities offset), cy (rows misaligned) or fx of its own
    right.p = P_right.reshape(-1).tolist()
    with pytest.raises(InputError, match="not rectified to one image plane.*CALIB_ZERO_DISPARITY"):
        camera_from_info(left, right)
    P_right[row, col] -= offset - 0.004  # the last digits of a P written with fewer of them
    right.p = P_right.reshape(-1).tolist()
    assert camera_from_info(left, right).baseline_m == pytest.approx(0.537, rel=1e-4)


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_camera_moving_forward_and_turning_left_is_rep103_plus_x_and_plus_yaw():
    T_world_cam = np.eye(4)
    T_world_cam[:3, 3] = [0.0, 0.0, 2.0]  # camera z forward
    # Turning left = rotating about the camera's -y axis (y points down).
    T_world_cam[:3, :3] = rotation_about(np.array([0.0, -1.0, 0.0]), 0.3)
    T_odom_base = base_motion(T_world_cam, mount_transform((0, 0, 0), (0, 0, 0)))
    np.testing.assert_allclose(T_odom_base[:3, 3], [2.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(rotation_vector(T_odom_base[:3, :3]), [0.0, 0.0, 0.3], atol=1e-12)
    pose = pose_from_matrix(T_odom_base)
    assert pose.position.x == pytest.approx(2.0)
    assert pose.orientation.z == pytest.approx(np.sin(0.15)) and pose.orientation.w == pytest.approx(np.cos(0.15))


@settings(max_examples=50, deadline=None)
@given(axis=st.tuples(*[st.floats(-1, 1)] * 3).filter(lambda a: np.linalg.norm(a) > 0.1),
       angle=st.floats(0.0, 3.1))
def test_quaternion_and_rotation_vector_agree_with_the_rotation(axis, angle):
    axis = np.asarray(axis) / np.linalg.norm(axis)
    R = rotation_about(axis, angle)
    qx, qy, qz, qw = quaternion_xyzw(R)
    np.testing.assert_allclose([qx, qy, qz], np.sin(angle / 2) * axis, atol=1e-9)
    assert qw == pytest.approx(np.cos(angle / 2), abs=1e-9)
    np.testing.assert_allclose(rotation_vector(R), angle * axis, atol=1e-6)


def test_rotate_covariance_moves_camera_z_variance_to_body_x():
    covariance = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    np.testing.assert_allclose(np.diag(rotate_covariance(covariance, R_BODY_OPTICAL)), [3, 1, 2, 6, 4, 5])


def test_transform_from_matrix_holds_the_translation_and_the_rotation():
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rotation_about(np.array([0.0, 0.0, 1.0]), 0.5), [1.0, -2.0, 3.0]
    transform = transform_from_matrix(T)
    assert (transform.translation.x, transform.translation.y, transform.translation.z) == (1.0, -2.0, 3.0)
    assert transform.rotation.z == pytest.approx(np.sin(0.25)) and transform.rotation.w == pytest.approx(np.cos(0.25))


def test_copy_header_is_a_new_object_with_the_same_stamp():
    header = Header(frame_id="a")
    header.stamp.sec, header.stamp.nanosec = 5, 7
    copy = copy_header(header, frame_id="b")
    header.stamp.sec = 9
    assert (copy.stamp.sec, copy.stamp.nanosec, copy.frame_id) == (5, 7, "b")
