"""What a robot's camera driver sends, end to end through vo_node over DDS: image_transport's compressed images
give the raw images' trajectory (PNG: lossless, so exactly), and raw (distorted) images with their camera_info D,
run with rectified_images:=false, give the rectified run's accuracy; with rectified_images left true a warning
says so."""

import cv2
import numpy as np
import pytest
from kitti_replay import NODE, TopicCollector, play_and_wait, start_vo_node, stop, synthetic_bag, to_bag
from nav_msgs.msg import Odometry

from yolopoint_ros.data.bag import BagWriter, camera_info_msg, camera_info_topic, image_msg, image_topic
from yolopoint_ros.data.kitti import KITTI_EPOCH_S, KittiSequence
from yolopoint_ros.data.poses import read_poses
from yolopoint_ros.geometry import R_BODY_OPTICAL
from yolopoint_ros.tools.demo import CAMERA_TOPICS

FRAMES = 16
DISTORTION = np.array([-0.15, 0.03, 0.0, 0.0, 0.0])  # barrel, about 11 % at the image corners (plumb_bob)
COMPRESSED_TOPICS = tuple(f"{t}/compressed" if t.endswith("image_raw") else t for t in CAMERA_TOPICS)


def distort(image: np.ndarray, K: np.ndarray) -> np.ndarray:
    """The image a lens with DISTORTION would have taken: each raw pixel samples its rectified position."""
    height, width = image.shape[:2]
    grid = np.stack(np.meshgrid(np.arange(width), np.arange(height)), axis=-1).reshape(-1, 1, 2).astype(np.float64)
    rectified = cv2.undistortPoints(grid, K, DISTORTION, P=K).reshape(height, width, 2).astype(np.float32)
    return cv2.remap(image, rectified[..., 0], rectified[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def distorted_bag(sequence: KittiSequence, bag) -> None:
    """The gray stereo pair, distorted, with camera_info K = P's intrinsics, D = DISTORTION, R = I."""
    with BagWriter(bag) as writer:
        for i in range(len(sequence)):
            stamp_ns = round(float(sequence.times[i]) * 1e9) + round(KITTI_EPOCH_S * 1e9)
            for cam, frame_id in ((0, "camera_gray_left"), (1, "camera_gray_right")):
                P = sequence.calib[f"P{cam}"]
                image = distort(sequence.image(i, cam), P[:, :3])
                writer.write(image_topic(cam), stamp_ns, image_msg(image, stamp_ns, frame_id))
                info = camera_info_msg(P, image.shape[1], image.shape[0], stamp_ns, frame_id, DISTORTION)
                writer.write(camera_info_topic(cam), stamp_ns, info)


def run(bag, log, topics=CAMERA_TOPICS, *params: str) -> np.ndarray:
    """The node's odometry positions (REP-103) for every frame of the bag."""
    collector = TopicCollector("image_inputs_test_client")
    collector.collect(f"{NODE}/odometry", Odometry)
    node = start_vo_node(log, *params)
    try:
        play_and_wait(bag, collector, FRAMES, topics)
    finally:
        code = stop(node)
        collector.close()
    assert code == 0, log.read_text()[-3000:]
    odometry = collector.messages()[f"{NODE}/odometry"]
    assert len(odometry) == FRAMES, log.read_text()[-3000:]
    return np.array([[o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z] for o in odometry])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("image_inputs")
    sequence_dir, raw_bag = synthetic_bag(folder, FRAMES, 6)
    truth = read_poses(sequence_dir.parent.parent / "poses" / "00.txt")[:, :3, 3] @ R_BODY_OPTICAL.T
    compressed_bag = to_bag(sequence_dir, folder / "compressed", "--compressed", "png")
    distorted_bag(KittiSequence(sequence_dir), folder / "distorted")
    return {
        "truth": truth,
        "raw": run(raw_bag, folder / "raw.log"),
        "compressed": run(compressed_bag, folder / "compressed.log", COMPRESSED_TOPICS, "image_transport:=compressed"),
        "undistorted": run(folder / "distorted", folder / "undistorted.log", CAMERA_TOPICS,
                           "rectified_images:=false"),
        "unrectified_log": folder / "unrectified.log",
        "unrectified": run(folder / "distorted", folder / "unrectified.log"),
    }


def drift(positions: np.ndarray, truth: np.ndarray) -> float:
    """End-point error as a fraction of the distance driven."""
    return float(np.linalg.norm(positions[-1] - truth[-1]) / np.sum(np.linalg.norm(np.diff(truth, axis=0), axis=1)))


def test_compressed_images_give_the_raw_images_trajectory(runs):
    np.testing.assert_allclose(runs["compressed"], runs["raw"], atol=1e-9)


def test_distorted_images_undistorted_point_by_point_are_as_accurate_as_rectified_ones(runs):
    rectified, undistorted = drift(runs["raw"], runs["truth"]), drift(runs["undistorted"], runs["truth"])
    # measured (urban seed 6, 16 frames, 10.8 m): rectified 0.98 %, undistorted 0.39 %, taken as rectified 5.0 %
    assert undistorted < 1.1 * rectified + 0.002
    # Taking the distorted pixels for rectified ones is measurably worse: the undistortion does the work.
    assert drift(runs["unrectified"], runs["truth"]) > undistorted


def test_distorted_camera_info_on_image_raw_with_rectified_images_true_warns_once(runs):
    log = runs["unrectified_log"].read_text()
    assert log.count("looks unrectified") == 1
    assert "Set -p rectified_images:=false" in log
