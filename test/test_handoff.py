"""The hand-off to a ROS 2 stack, end to end over DDS: bag_player replays a synthetic KITTI bag through vo_node
(bundled YOLOPoint, stereo) and this process checks /tf, /tf_static, ~/landmarks and ~/detections_2d against
~/odometry, ~/keypoints, ~/detections and camera_info, frame by frame."""

import json
import signal
import subprocess
import time

import numpy as np
import pytest
from kitti_replay import LATCHED, NODE, TOOL, TopicCollector, play_and_wait, start_vo_node, stop, synthetic_bag
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CameraInfo, PointCloud2
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage
from vision_msgs.msg import Detection2DArray

from yolopoint_ros.data.bag import camera_info_topic
from yolopoint_ros.geometry import invert_transform
from yolopoint_ros.ros.client import (
    detections_from_detection2d_array,
    detections_from_msg,
    keypoints_from_msg,
    landmarks_from_msg,
)
from yolopoint_ros.ros.conversions import pose_to_matrix, transform_to_matrix
from yolopoint_ros.ros.frames import mount_transform

FRAMES = 12
MAP_RANGE_M = 20.0


def stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    """Every message of one replay, by topic: {topic: [msg, ...]} (the node's outputs, TF and camera_info), and
    under "landmark_map" the summary of a landmark_map process that mapped the replay."""
    folder = tmp_path_factory.mktemp("handoff")
    _, bag = synthetic_bag(folder, FRAMES, 3)
    collector = TopicCollector("handoff_test_client")
    for name, kind in (("odometry", Odometry), ("keypoints", PointCloud2), ("landmarks", PointCloud2),
                       ("detections", PointCloud2), ("detections_2d", Detection2DArray)):
        collector.collect(f"{NODE}/{name}", kind)
    collector.collect("/tf", TFMessage)
    collector.collect("/tf_static", TFMessage, LATCHED)
    collector.collect(f"{NODE}/class_names", String, LATCHED)
    collector.collect(camera_info_topic(0), CameraInfo)
    node = start_vo_node(folder / "node.log")
    # Stopped after the node, as yolopoint_demo does (an --idle-timeout would cut a node held up that long).
    mapper = subprocess.Popen([*TOOL, "yolopoint_ros.ros.landmark_map", "--out", str(folder / "map"),
                               "--max-range", str(MAP_RANGE_M)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and collector.node.count_subscribers(f"{NODE}/landmarks") < 2:
            time.sleep(0.1)  # ours and the map's
        play_and_wait(bag, collector, FRAMES)
    finally:
        code = stop(node)
        mapper.send_signal(signal.SIGINT)
        try:
            mapper_output = mapper.communicate(timeout=60)[0]
        finally:
            mapper.kill()
            collector.close()
    assert code == 0, (folder / "node.log").read_text()[-3000:]
    assert mapper.returncode == 0, mapper_output
    received = collector.messages()
    assert len(received[f"{NODE}/odometry"]) == FRAMES, (folder / "node.log").read_text()[-3000:]
    return {**received, "landmark_map": json.loads((folder / "map" / "landmark_map.json").read_text()),
            "map_folder": folder / "map"}


def by_stamp(messages: list) -> dict[int, object]:
    return {stamp_ns(m.header): m for m in messages}


def test_tf_carries_odom_to_base_link_at_every_odometry_stamp_with_the_same_pose(replay):
    tf = {stamp_ns(t.header): t for message in replay["/tf"] for t in message.transforms}
    for odometry in replay[f"{NODE}/odometry"]:
        edge = tf[stamp_ns(odometry.header)]
        assert (edge.header.frame_id, edge.child_frame_id) == ("odom", "base_link")
        assert (odometry.header.frame_id, odometry.child_frame_id) == ("odom", "base_link")
        np.testing.assert_allclose(transform_to_matrix(edge.transform), pose_to_matrix(odometry.pose.pose), atol=1e-6)
    assert len(tf) == FRAMES
    # The car drives forward: x grows in odom (REP-103), the base stays level.
    last = pose_to_matrix(replay[f"{NODE}/odometry"][-1].pose.pose)
    assert last[0, 3] > 2.0 and abs(last[2, 3]) < 0.2


def test_tf_static_mounts_the_camera_on_base_link_in_optical_axes(replay):
    (static,) = [t for message in replay["/tf_static"] for t in message.transforms]
    assert (static.header.frame_id, static.child_frame_id) == ("base_link", "camera_gray_left")
    np.testing.assert_allclose(transform_to_matrix(static.transform), mount_transform((0, 0, 0), (0, 0, 0)), atol=1e-9)


def test_landmarks_chained_through_tf_project_onto_their_keypoints(replay):
    """odom -> base_link (/tf) · base_link -> camera (/tf_static) puts each landmark in odom; moved back into the
    camera at the same stamp and projected with camera_info's K, it lands on its keypoint."""
    tf = {stamp_ns(t.header): transform_to_matrix(t.transform) for message in replay["/tf"] for t in message.transforms}
    T_base_cam = transform_to_matrix(replay["/tf_static"][0].transforms[0].transform)
    K = np.asarray(replay[camera_info_topic(0)][0].k, float).reshape(3, 3)
    keypoints = by_stamp(replay[f"{NODE}/keypoints"])
    checked = inliers = 0
    for cloud in replay[f"{NODE}/landmarks"]:
        stamp = stamp_ns(cloud.header)
        assert cloud.header.frame_id == "camera_gray_left"
        landmarks = landmarks_from_msg(cloud)
        T_odom_cam = tf[stamp] @ T_base_cam
        points_odom = landmarks.points @ T_odom_cam[:3, :3].T + T_odom_cam[:3, 3]
        T_cam_odom = invert_transform(T_odom_cam)
        in_camera = points_odom @ T_cam_odom[:3, :3].T + T_cam_odom[:3, 3]
        projected = in_camera @ K.T
        projected = projected[:, :2] / projected[:, 2:]
        frame_keypoints = keypoints_from_msg(keypoints[stamp])
        index = {int(track): i for i, track in enumerate(frame_keypoints.track_ids)}
        assert all(int(track) in index for track in landmarks.track_ids)  # landmarks are static keypoints
        uv = frame_keypoints.uv[[index[int(track)] for track in landmarks.track_ids]]
        np.testing.assert_array_less(np.linalg.norm(projected - uv, axis=1), 0.5)
        assert np.all(landmarks.points[:, 2] > 0)  # in front of the camera
        checked += len(landmarks.points)
        inliers += int(landmarks.inlier.sum())
    assert len(replay[f"{NODE}/landmarks"]) == FRAMES
    assert checked > 50 * FRAMES and inliers > 0.3 * checked  # measured: see the README's hand-off section


def test_detections_2d_hold_the_same_boxes_classes_and_scores_as_the_detections_table(replay):
    class_names = json.loads(replay[f"{NODE}/class_names"][0].data)
    tables = by_stamp(replay[f"{NODE}/detections"])
    boxes = 0
    for message in replay[f"{NODE}/detections_2d"]:
        table = detections_from_msg(tables[stamp_ns(message.header)])
        vision = detections_from_detection2d_array(message, class_names)
        np.testing.assert_allclose(vision.boxes_px, table.boxes_px, atol=1e-3)
        np.testing.assert_array_equal(vision.class_ids, table.class_ids)
        np.testing.assert_allclose(vision.scores, table.scores, rtol=1e-6)
        assert message.header.frame_id == "camera_gray_left"
        boxes += len(table.scores)
    assert len(replay[f"{NODE}/detections_2d"]) == FRAMES and boxes > 0  # urban seed 3 has parked and moving cars


def test_landmark_map_puts_each_track_in_one_place_of_odom(replay):
    """A track's observations from different frames, mapped into odom through /tf, land together: the topics and
    TF agree (a wrong stamp, frame or mounting would smear them by the car's motion, about 1 m a frame). What is
    left is stereo depth noise, which grows with the square of the range: hence --max-range."""
    summary = replay["landmark_map"]
    assert summary["clouds_mapped"] == FRAMES and summary["extrapolation_errors"] == 0
    assert summary["tracks_seen_twice"] > 50 and summary["landmarks_beyond_range"] > 0
    # measured on urban seed 3 (12 frames, 640×192, within 20 m): median 0.10 m, p90 0.55 m
    assert summary["spread_median_m"] < 0.2 and summary["spread_p90_m"] < 1.5
    for name in ("landmarks.ply", "landmarks_top.png"):
        assert (replay["map_folder"] / name).stat().st_size > 0
