"""A whole synthetic drive: calibration, ego poses, the built scene, and rendering of any frame's views."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path as FilePath

import numpy as np

from yolopoint_ros.data.kitti import KittiWriter, ObjectLabel
from yolopoint_ros.data.synth import scenarios
from yolopoint_ros.data.synth.geometry import Path, invert_pose, make_pose
from yolopoint_ros.data.synth.labels import frame_labels
from yolopoint_ros.data.synth.renderer import Renderer, View
from yolopoint_ros.data.synth.scene import Scene, SceneBuilder
from yolopoint_ros.data.synth.sensor import Sensor, exposure_gains
from yolopoint_ros.errors import ConfigError

# KITTI odometry sequence 00 (cameras 0/1) at 1241×376; other sizes scale the intrinsics.
KITTI_SIZE = (1241, 376)
FX, CX, CY = 718.856, 607.1928, 185.2157
BASELINE_M = 0.537
FRAME_RATE_HZ = 10.0


def synth_projections(width: int, height: int) -> dict[str, np.ndarray]:
    """P0..P3 like KITTI 00, scaled to the image size (square pixels). P2/P3 equal P0/P1: the colour
    images are rendered from the grey cameras' viewpoints, so no calibration offset would be honest."""
    scale_x, scale_y = width / KITTI_SIZE[0], height / KITTI_SIZE[1]
    f = FX * scale_x
    P0 = np.array([[f, 0.0, CX * scale_x, 0.0], [0.0, f, CY * scale_y, 0.0], [0.0, 0.0, 1.0, 0.0]])
    P1 = P0.copy()
    P1[0, 3] = -f * BASELINE_M
    return {"P0": P0, "P1": P1, "P2": P0.copy(), "P3": P1.copy()}


@dataclass(frozen=True)
class SynthFrame:
    """One rendered frame: images [grey left, grey right, colour left, colour right], the left view's labels,
    and the exact depth in metres of the left and right views (0 = nothing drawn: sky, beyond FAR_M)."""

    images: list[np.ndarray]
    labels: list[ObjectLabel]
    depths: list[np.ndarray]


def depth_from_inverse(inverse_depth: np.ndarray) -> np.ndarray:
    """Metres from the renderer's inverse-depth buffer, 0 where nothing was drawn."""
    depth = np.zeros_like(inverse_depth)
    np.divide(1.0, inverse_depth, out=depth, where=inverse_depth > 0)
    return depth


@dataclass
class SynthWorld:
    """Everything needed to render frame k: the scene (in its own frame), T_world_scene, T_world_cam0 poses."""

    scene: Scene
    T_world_scene: np.ndarray
    poses: np.ndarray  # N×4×4 T_world_cam0, world = first camera frame
    width: int
    height: int
    seed: int
    gains: np.ndarray  # N×2 exposure gain per frame and camera

    def __post_init__(self) -> None:
        self.projections = synth_projections(self.width, self.height)
        self.K = self.projections["P0"][:, :3]
        self.renderer = Renderer(self.K, self.width, self.height, self.scene.textures)
        self.sensor = Sensor(self.seed, self.width, self.height)

    def __len__(self) -> int:
        return len(self.poses)

    def T_cam_scene(self, k: int, cam: int) -> np.ndarray:  # noqa: N802  (pose naming)
        """Camera 0 (left) or 1 (right, +baseline along x) from the scene frame at frame k."""
        T_cam0_scene = invert_pose(self.poses[k]) @ self.T_world_scene
        if cam == 0:
            return T_cam0_scene
        return make_pose(np.eye(3), np.array([-BASELINE_M, 0.0, 0.0])) @ T_cam0_scene

    def render_view(self, k: int, cam: int) -> View:
        """Ideal (noise-free) render of camera 0 or 1 at frame k; camera 0 also gets the owner buffer."""
        T_cam_scene = self.T_cam_scene(k, cam)
        placed = [(self.scene.static, T_cam_scene)]
        placed += [(actor.mesh, T_cam_scene @ actor.poses[k]) for actor in self.scene.actors]
        R_cam_world = T_cam_scene[:3, :3] @ invert_pose(self.T_world_scene)[:3, :3]
        return self.renderer.render(R_cam_world, placed, with_owner=cam == 0)

    def frame(self, k: int) -> SynthFrame:
        """Images, labels and depths of frame k."""
        left, right = self.render_view(k, 0), self.render_view(k, 1)
        assert left.owner is not None  # camera 0 always renders its owner buffer
        labels = frame_labels(self.K, self.T_cam_scene(k, 0), self.scene.actors, k, left.owner)
        grey_left, colour_left = self.sensor.expose(left.image, float(self.gains[k, 0]), (self.seed, 3, k, 0))
        grey_right, colour_right = self.sensor.expose(right.image, float(self.gains[k, 1]), (self.seed, 3, k, 1))
        return SynthFrame([grey_left, grey_right, colour_left, colour_right], labels,
                          [depth_from_inverse(left.inverse_depth), depth_from_inverse(right.inverse_depth)])

    def trajectory_length_m(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.poses[:, :3, 3], axis=0), axis=1)))


def build_world(scenario: str, seed: int, num_frames: int, size: tuple[int, int] = KITTI_SIZE,
                trajectory: np.ndarray | None = None) -> SynthWorld:
    """Build a scenario's world for a seed; with `trajectory` (N×4×4 T_world_cam0) the ego follows it."""
    if scenario not in scenarios.SCENARIOS:
        raise ConfigError(f"scenario {scenario!r} is unknown; use one of {', '.join(scenarios.SCENARIOS)}")
    if num_frames < 1:
        raise ConfigError(f"frames must be at least 1, got {num_frames}")
    width, height = size
    if width < 16 or height < 16:
        raise ConfigError(f"image size {width}x{height} is too small; use at least 16x16 (KITTI: 1241x376)")
    route_rng = np.random.default_rng([seed, 0])
    if trajectory is not None:
        if len(trajectory) < num_frames:
            raise ConfigError(f"trajectory has {len(trajectory)} poses but {num_frames} frames were asked; "
                              "ask for fewer frames or give a longer poses file")
        poses = np.asarray(trajectory[:num_frames], dtype=float)
        path, s_ego = Path.from_camera_centres(poses[:, :3, 3], scenarios.CAMERA_HEIGHT_M, scenarios.BEHIND_M,
                                               scenarios.AHEAD_M)
        T_world_scene = np.eye(4)
    else:
        path, s_ego, T_scene_cam = scenarios.scenario_route(scenario, route_rng, num_frames)
        T_world_scene = invert_pose(T_scene_cam[0])
        poses = np.einsum("ij,njk->nik", T_world_scene, T_scene_cam)
        poses[0] = np.eye(4)
    builder = SceneBuilder(path, np.random.default_rng([seed, 1]))
    layout = scenarios.LAYOUTS[scenario]
    scenarios.build_street(builder, layout)
    scenarios.populate(builder, scenario, layout, s_ego)
    gains = exposure_gains(np.random.default_rng([seed, 2]), num_frames)
    return SynthWorld(builder.build(), T_world_scene, poses, width, height, seed, gains)


def write_world(world: SynthWorld, out_dir: str | os.PathLike, sequence: str = "00",
                with_depth: bool = False) -> FilePath:
    """Render every frame into the KITTI layout under out_dir (with depth_0/ and depth_1/ if asked); returns
    the sequence folder."""
    writer = KittiWriter(out_dir, sequence)
    writer.write_calib(world.projections)

    def write_frame(k: int, frame: SynthFrame) -> None:
        for cam, image in enumerate(frame.images):
            writer.write_image(k, cam, image)
        if with_depth:
            for cam, depth in enumerate(frame.depths):
                writer.write_depth(k, cam, depth)
        writer.write_labels(k, frame.labels)

    # PNG encoding (OpenCV, GIL released) of frame k overlaps the rendering of frame k + 1.
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending = None
        for k in range(len(world)):
            frame = world.frame(k)
            if pending is not None:
                pending.result()
            pending = pool.submit(write_frame, k, frame)
        if pending is not None:
            pending.result()
    writer.write_times(np.arange(len(world)) / FRAME_RATE_HZ)
    writer.write_poses(world.poses)
    return writer.path
