"""Synthetic KITTI world: exact projection, determinism, labels, scenario trajectories, the kitti_synth tool."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from yolopoint_ros.data.kitti import KittiSequence
from yolopoint_ros.data.poses import write_poses
from yolopoint_ros.data.synth.geometry import make_pose, pitch_roll_rotation, yaw_rotation
from yolopoint_ros.data.synth.labels import actor_moving, frame_labels
from yolopoint_ros.data.synth.renderer import MeshBuilder
from yolopoint_ros.data.synth.scene import Actor, Scene, box_faces
from yolopoint_ros.data.synth.textures import Texture
from yolopoint_ros.data.synth.world import SynthWorld, build_world
from yolopoint_ros.tools import kitti_synth

SMALL = (620, 188)


def _checker(n: int) -> np.ndarray:
    tex = np.zeros((n, n, 3), np.uint8)
    tex[: n // 2, : n // 2] = 255
    tex[n // 2 :, n // 2 :] = 255
    return tex


def _digest(root: Path) -> str:
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


@pytest.mark.parametrize(
    ("point", "yaw", "pitch", "texels"),
    [((0.3, 0.1, 3.0), 0.0, 0.0, 64), ((1.234, -0.567, 8.9), 0.5, 0.2, 256), ((-2.71, 0.83, 17.3), -0.4, 0.0, 64)],
)
def test_marker_corner_appears_where_calibration_projects_it(point, yaw, pitch, texels) -> None:
    # A checkerboard quad whose centre X-corner sits at a known 3D point, rendered into both cameras.
    X = np.array(point)
    T = make_pose(yaw_rotation(yaw) @ pitch_roll_rotation(pitch, 0.1), X)
    mesh = MeshBuilder()
    mesh.add_quad(box_faces((0.6, 0.6, 0.0))["back"] @ T[:3, :3].T + T[:3, 3], 0, two_sided=True)
    world = SynthWorld(Scene([Texture(_checker(texels))], mesh.build(), []), np.eye(4), np.eye(4)[None],
                       *SMALL, seed=0, gains=np.ones((1, 2)))
    images = world.frame(0).images  # with blur, exposure and noise
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    for cam in (0, 1):
        x = world.projections[f"P{cam}"] @ np.append(X, 1.0)
        expected = x[:2] / x[2]
        ideal = cv2.cvtColor(world.render_view(0, cam).image, cv2.COLOR_BGR2GRAY)
        for image in (ideal, images[cam]):
            start = np.array([[expected + 1.3]], np.float32)  # start off the answer
            found = cv2.cornerSubPix(image, start, (4, 4), (-1, -1), criteria).ravel()
            # Measured: <= 0.05 px (ideal and noisy); the requirement is 0.5 px.
            assert np.linalg.norm(found - expected) < 0.2, (cam, found, expected)


def test_same_seed_same_bytes_other_seed_other_world(tmp_path: Path) -> None:
    args = ["--frames", "3", "--size", "320x96", "--scenario", "urban"]
    assert kitti_synth.main([str(tmp_path / "a"), "--seed", "7", *args]) == 0
    assert kitti_synth.main([str(tmp_path / "b"), "--seed", "7", *args]) == 0
    assert kitti_synth.main([str(tmp_path / "c"), "--seed", "8", *args]) == 0
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")
    image_a = cv2.imread(str(tmp_path / "a/sequences/00/image_0/000002.png"), cv2.IMREAD_GRAYSCALE)
    image_c = cv2.imread(str(tmp_path / "c/sequences/00/image_0/000002.png"), cv2.IMREAD_GRAYSCALE)
    assert np.mean(np.abs(image_a.astype(int) - image_c.astype(int))) > 10


def test_written_sequence_reads_back_as_kitti(tmp_path: Path) -> None:
    assert kitti_synth.main([str(tmp_path), "--frames", "4", "--size", "620x188", "--scenario", "alongside",
                             "--sequence", "07", "--seed", "1"]) == 0
    seq = KittiSequence(tmp_path / "sequences" / "07")
    assert len(seq) == 4 and seq.has_labels
    assert seq.camera.fx == pytest.approx(718.856 * 620 / 1241) and seq.camera.baseline_m == pytest.approx(0.537)
    assert (seq.camera.width, seq.camera.height) == SMALL
    np.testing.assert_allclose(seq.times, [0.0, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(seq.poses[0], np.eye(4), atol=1e-12)
    assert seq.image(0, 2).shape == (188, 620, 3) and seq.image(0, 1).shape == (188, 620)
    classes = {label.class_name for label in seq.labels(1)}
    assert "Truck" in classes  # the big vehicle beside the camera
    assert len(seq.gt_boxes(1)) == len(seq.labels(1))


def test_full_size_calibration_is_kitti_00(tmp_path: Path) -> None:
    assert kitti_synth.main([str(tmp_path), "--frames", "1", "--scenario", "highway"]) == 0
    seq = KittiSequence(tmp_path / "sequences" / "00")
    P0, P1 = seq.calib["P0"], seq.calib["P1"]
    assert (P0[0, 0], P0[1, 1], P0[0, 2], P0[1, 2]) == pytest.approx((718.856, 718.856, 607.1928, 185.2157))
    assert P1[0, 3] == pytest.approx(-718.856 * 0.537)
    assert seq.image(0).shape == (376, 1241)
    assert seq.color_camera is not None and seq.color_camera.baseline_m == pytest.approx(0.537)


def test_moving_car_boxes_contain_their_projected_centres() -> None:
    world = build_world("urban", 11, 60, SMALL)
    checked_moving = checked_parked = 0
    for k in range(0, 60, 2):
        view = world.render_view(k, 0)
        T_cam_scene = world.T_cam_scene(k, 0)
        labels = frame_labels(world.K, T_cam_scene, world.scene.actors, k, view.owner)
        actors = {actor.track_id: actor for actor in world.scene.actors}
        for label in labels:
            actor = actors[label.track_id]
            assert label.class_name == actor.class_name
            assert label.moving == actor_moving(actor, k)
            if label.class_name not in ("Car", "Van", "Truck"):
                continue
            centre = (T_cam_scene @ actor.poses[k])[:3, 3]
            u, v = (world.K @ centre)[:2] / centre[2]
            if centre[2] < 1.0 or not (0 <= u < SMALL[0] and 0 <= v < SMALL[1]):
                continue
            x0, y0, x1, y1 = label.box
            assert x0 <= u <= x1 and y0 <= v <= y1
            step = np.linalg.norm(actor.poses[min(k + 1, 59)][:3, 3] - actor.poses[max(k - 1, 0)][:3, 3])
            assert (step > 0.01) == label.moving
            checked_moving += label.moving
            checked_parked += not label.moving
    assert checked_moving >= 25 and checked_parked >= 30  # measured 52 / 68 for this seed


def _car_behind_wall(wall: bool) -> tuple[SynthWorld, Actor]:
    texture = Texture(np.full((8, 8, 3), 128, np.uint8))
    car = MeshBuilder()
    for corners in box_faces((1.8, 1.5, 4.2)).values():
        car.add_quad(corners, 0)
    # The car drives away along z at 1 m/frame, 12 m ahead and 1 m to the right.
    poses = np.stack([make_pose(np.eye(3), np.array([1.0, 0.9, 12.0 + k])) for k in range(2)])
    actor = Actor(5, "Car", (1.8, 1.5, 4.2), car.build(owner=0), poses)
    static = MeshBuilder()
    if wall:  # 4 m wide, 3 m tall, 6 m ahead: hides the whole car
        static.add_quad(np.array([[-1.0, -1.5, 6.0], [3.0, -1.5, 6.0], [3.0, 1.65, 6.0], [-1.0, 1.65, 6.0]]), 0)
    world = SynthWorld(Scene([texture], static.build(), [actor]), np.eye(4), np.tile(np.eye(4), (2, 1, 1)),
                       *SMALL, seed=0, gains=np.ones((2, 2)))
    return world, actor


def test_label_is_the_clipped_projection_of_the_3d_box_and_hidden_objects_get_none() -> None:
    world, actor = _car_behind_wall(wall=False)
    labels = world.frame(0).labels
    assert len(labels) == 1 and labels[0].track_id == 5 and labels[0].moving
    corners = np.array([[x, y, z] for x in (-0.9, 0.9) for y in (-0.75, 0.75) for z in (-2.1, 2.1)]) + [1.0, 0.9, 12]
    uv = (world.K @ corners.T).T
    uv = uv[:, :2] / uv[:, 2:]
    np.testing.assert_allclose(labels[0].box, [*uv.min(axis=0), *uv.max(axis=0)], atol=1e-9)
    hidden, _ = _car_behind_wall(wall=True)
    assert hidden.frame(0).labels == []


@pytest.mark.parametrize(("scenario", "min_m", "max_m"), [("urban", 100, 220), ("highway", 300, 450),
                                                          ("alongside", 100, 175)])
def test_scenario_trajectory_length_and_shape(scenario: str, min_m: float, max_m: float) -> None:
    world = build_world(scenario, 3, 150, SMALL)
    assert min_m < world.trajectory_length_m() < max_m
    steps = np.linalg.norm(np.diff(world.poses[:, :3, 3], axis=0), axis=1)
    if scenario == "urban":
        assert steps.std() > 0.05  # speed changes
        forward = world.poses[:, :3, 2]
        heading_change = np.degrees(np.arccos(np.clip(forward[0] @ forward[-1], -1, 1)))
        assert heading_change > 30  # at least one turn in 150 frames (measured: 132° for this seed)


def test_alongside_vehicle_covers_the_image_at_nearly_ego_speed() -> None:
    world = build_world("alongside", 2, 60, SMALL)
    coverage = np.mean(world.render_view(30, 0).owner >= 0)
    assert coverage > 0.3  # measured 0.51-0.84 over these 60 frames
    bus = world.scene.actors[[a.class_name for a in world.scene.actors].index("Truck")]
    ego_step = np.linalg.norm(world.poses[31, :3, 3] - world.poses[30, :3, 3])
    T_cam_bus = [np.linalg.inv(world.poses[k]) @ world.T_world_scene @ bus.poses[k] for k in (30, 31)]
    relative_step = np.linalg.norm(T_cam_bus[1][:3, 3] - T_cam_bus[0][:3, 3])
    assert ego_step > 0.8 and relative_step < 0.15


def test_trajectory_option_follows_the_poses_file(tmp_path: Path) -> None:
    k = np.arange(12)
    yaw = 0.02 * k  # a gentle right turn at 1.2 m/frame with a slope
    poses = np.stack([make_pose(yaw_rotation(a), np.array([1.2 * np.sin(a) * i, 0.01 * i, 1.2 * i]))
                      for i, a in zip(k, yaw, strict=True)])
    poses[0] = np.eye(4)
    write_poses(tmp_path / "in.txt", poses)
    out = tmp_path / "out"
    assert kitti_synth.main([str(out), "--trajectory", str(tmp_path / "in.txt"), "--frames", "10",
                             "--size", "320x96", "--scenario", "highway"]) == 0
    seq = KittiSequence(out / "sequences" / "00")
    assert len(seq) == 10
    np.testing.assert_allclose(seq.poses, poses[:10], atol=1e-8)
    assert kitti_synth.main([str(tmp_path / "bad"), "--trajectory", str(tmp_path / "in.txt"),
                             "--frames", "50", "--size", "320x96"]) == 2


def _stereo_pnp_step_error(world: SynthWorld, k: int, drop_labelled: bool) -> tuple[float, float]:
    """(translation error, true step) of a plain ORB stereo-PnP estimate of the motion from frame k to k+1."""
    first, second = world.frame(k), world.frame(k + 1)
    (left, right, *_), labels0 = first.images, first.labels
    next_left, labels1 = second.images[0], second.labels
    orb = cv2.ORB_create(3000)
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)

    def features(image: np.ndarray, labels) -> tuple[np.ndarray, np.ndarray]:
        keypoints, descriptors = orb.detectAndCompute(image, None)
        points = np.float32([kp.pt for kp in keypoints])
        keep = np.ones(len(points), bool)
        for label in labels if drop_labelled else []:
            x0, y0, x1, y1 = label.box
            keep &= ~((points[:, 0] >= x0) & (points[:, 0] <= x1) & (points[:, 1] >= y0) & (points[:, 1] <= y1))
        return points[keep], descriptors[keep]

    pts_l, desc_l = features(left, labels0)
    pts_r, desc_r = features(right, [])
    pts_n, desc_n = features(next_left, labels1)
    stereo = [m for m in matcher.match(desc_l, desc_r)
              if abs(pts_l[m.queryIdx, 1] - pts_r[m.trainIdx, 1]) < 1.0
              and pts_l[m.queryIdx, 0] - pts_r[m.trainIdx, 0] > 1.0]
    left_idx = np.array([m.queryIdx for m in stereo])
    X = cv2.triangulatePoints(world.projections["P0"], world.projections["P1"], pts_l[left_idx].T,
                              pts_r[[m.trainIdx for m in stereo]].T)
    X = (X[:3] / X[3]).T
    temporal = matcher.match(desc_l[left_idx], desc_n)
    _, rvec, tvec, _ = cv2.solvePnPRansac(np.float32([X[m.queryIdx] for m in temporal]),
                                          np.float32([pts_n[m.trainIdx] for m in temporal]), world.K, None,
                                          reprojectionError=1.0, iterationsCount=500)
    T_next_cam_gt = np.linalg.inv(world.poses[k + 1]) @ world.poses[k]
    return float(np.linalg.norm(tvec.ravel() - T_next_cam_gt[:3, 3])), float(np.linalg.norm(T_next_cam_gt[:3, 3]))


def test_stereo_vo_recovers_ground_truth_motion_in_urban() -> None:
    # Images, calibration and poses agree: a textbook stereo PnP finds the true step (measured 3-6 cm of 0.7-0.85 m).
    world = build_world("urban", 0, 70, SMALL)
    for k in (5, 60):
        error, step = _stereo_pnp_step_error(world, k, drop_labelled=False)
        assert step > 0.5 and error < 0.2


def test_alongside_truck_fools_unfiltered_vo_at_full_size() -> None:
    # The vehicle beside the camera biases the motion toward zero unless keypoints in its box are dropped.
    world = build_world("alongside", 0, 70)  # 1241x376
    unfiltered, step = _stereo_pnp_step_error(world, 40, drop_labelled=False)
    filtered, _ = _stereo_pnp_step_error(world, 40, drop_labelled=True)
    assert unfiltered > 0.5 * step  # measured 1.12 m error on a 1.11 m step (RANSAC locks onto the truck)
    assert filtered < 0.15  # measured 0.02 m here, 0.02-0.15 m over frames 10-60
