"""A tiny exact stereo world for VO tests: two textured walls (4 m and 20 m) seen by a rig sliding sideways.

Depths, steps and baseline make every image shift by whole pixels, so images are exact crops.
"""

import cv2
import numpy as np

from yolopoint_ros.camera import Camera
from yolopoint_ros.vo.types import Frame

WIDTH, HEIGHT = 320, 240
FX = 400.0
BASELINE_M = 0.4
STEP_M = 0.1  # sideways per frame
# Left half of the image: a wall at 4 m; right half: a wall at 20 m. Depths are chosen so both walls
# slide and shift between the stereo images by whole pixels: the images are exact.
WALL_DEPTHS_M = (4.0, 20.0)
SHIFTS_PX = tuple(int(FX * STEP_M / z) for z in WALL_DEPTHS_M)  # 10 px, 2 px per step
DISPARITIES_PX = tuple(int(FX * BASELINE_M / z) for z in WALL_DEPTHS_M)  # 40 px, 8 px
CAMERA = Camera(FX, FX, WIDTH / 2, HEIGHT / 2, WIDTH, HEIGHT, BASELINE_M)


def wall_texture(frames: int, seed: int) -> np.ndarray:
    """Blocky random texture (corners everywhere) wide enough for `frames` steps of the near wall."""
    rng = np.random.default_rng(seed)
    width = WIDTH + max(DISPARITIES_PX) + max(SHIFTS_PX) * frames
    blocks = rng.integers(0, 256, (HEIGHT // 6, width // 6 + 1), dtype=np.uint8)
    texture = cv2.resize(blocks, (blocks.shape[1] * 6, blocks.shape[0] * 6), interpolation=cv2.INTER_NEAREST)
    return cv2.GaussianBlur(texture[:HEIGHT, :width], (3, 3), 0.7)


def wall_view(textures: tuple[np.ndarray, np.ndarray], k: int, camera_x_px: tuple[int, int]) -> np.ndarray:
    """What a camera sees after k steps; camera_x_px: its extra shift on each wall (stereo baseline)."""
    half = WIDTH // 2
    near, far = (np.ascontiguousarray(texture[:, u0 + k * shift:u0 + k * shift + WIDTH])
                 for texture, u0, shift in zip(textures, camera_x_px, SHIFTS_PX, strict=True))
    return np.hstack([near[:, :half], far[:, half:]])


def wall_frame(textures: tuple[np.ndarray, np.ndarray], k: int, gt_boxes: np.ndarray | None = None) -> Frame:
    """Frame k: the rig is k steps to the right (+x), so each wall appears shifted left by k shifts."""
    left = wall_view(textures, k, DISPARITIES_PX)
    right = wall_view(textures, k, tuple(2 * d for d in DISPARITIES_PX))
    return Frame(stamp_s=0.1 * k, left=left, right=right, gt_boxes=gt_boxes, index=k)


def black_frame(k: int) -> Frame:
    black = np.zeros((HEIGHT, WIDTH), np.uint8)
    return Frame(stamp_s=0.1 * k, left=black, right=black, index=k)


def write_wall_sequence(root, frames: int, labels: bool = False):
    """The wall world as a KITTI-format sequence <root>/sequences/00 (+ poses, optional labels); returns its path."""
    from yolopoint_ros.data.kitti import KittiWriter, ObjectLabel

    textures = wall_texture(frames, seed=0), wall_texture(frames, seed=1)
    writer = KittiWriter(root, "00")
    P0 = np.array([[FX, 0, CAMERA.cx, 0], [0, FX, CAMERA.cy, 0], [0, 0, 1, 0]])
    P1 = P0.copy()
    P1[0, 3] = -FX * BASELINE_M
    writer.write_calib({"P0": P0, "P1": P1, "P2": P0, "P3": P1})
    writer.write_times(0.1 * np.arange(frames))
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, 0, 3] = STEP_M * np.arange(frames)
    writer.write_poses(poses)
    for k in range(frames):
        frame = wall_frame(textures, k)
        writer.write_image(k, 0, frame.left)
        writer.write_image(k, 1, frame.right)
        if labels:
            writer.write_labels(k, [ObjectLabel(track_id=1, class_name="Car", moving=True,
                                                box=(20.0, 40.0, 120.0, 200.0))])
    return writer.path
