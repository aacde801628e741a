"""Where the pixels of one training image lie in the other image of a pair: by a homography, or, for two views of
the synthetic world (stereo, or the same camera some frames later), by exact depth and the relative pose.

A correspondence map is H×W×2 (u, v) of each pixel of the first image in the second, with an H×W mask of the
pixels that are visible in the second image (inside it, not occluded there, and not on a moving object).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from yolopoint_ros.data.kitti import KittiSequence
from yolopoint_ros.errors import DatasetError
from yolopoint_ros.geometry import invert_transform, warp_points
from yolopoint_ros.train.homographies import inside

# A transferred point is visible in the second view when the depth there agrees within this fraction: the
# renderer's depth is exact and stored to 4 mm, so what fails is an occluder, not noise.
DEPTH_TOLERANCE = 0.03
MIN_DEPTH_M = 0.1


def pixel_grid(hw: tuple[int, int]) -> np.ndarray:
    """(H·W)×2 float64 (u, v) of every pixel centre, row by row."""
    v, u = np.mgrid[0:hw[0], 0:hw[1]]
    return np.stack((u.ravel(), v.ravel()), axis=1).astype(np.float64)


def homography_correspondence(H: np.ndarray, hw: tuple[int, int],
                              warped_valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The correspondence map of a homography pair of hw images; visible where the warp lands on a valid pixel."""
    warped = warp_points(pixel_grid(hw), H)
    visible = inside(warped, *hw)
    rounded = np.rint(warped[visible]).astype(np.int64)
    visible[visible] = warped_valid[rounded[:, 1], rounded[:, 0]] > 0
    return warped.reshape(*hw, 2).astype(np.float32), visible.reshape(hw)


def transfer_points(points_px: np.ndarray, depth_first: np.ndarray, K: np.ndarray, T_second_first: np.ndarray,
                    depth_second: np.ndarray, static_first: np.ndarray | None = None,
                    tolerance: float = DEPTH_TOLERANCE) -> tuple[np.ndarray, np.ndarray]:
    """N×2 pixels of the first view -> (N×2 pixels in the second view, N visibility flags).

    Each point is lifted with the depth of its nearest pixel, moved by T_second_first (4×4, same intrinsics K in
    both views) and projected. It is visible when it had a depth (not sky), lands inside the second image with
    the depth that image shows there (else something occludes it), and, if `static_first` (H×W bool) is given,
    lies on a static pixel: a moving object does not follow the camera's relative pose.
    """
    points_px = np.asarray(points_px, np.float64).reshape(-1, 2)
    visible = inside(points_px, *depth_first.shape)
    pixel = np.rint(points_px).astype(np.int64)
    pixel[~visible] = 0
    z = depth_first[pixel[:, 1], pixel[:, 0]].astype(np.float64)
    visible &= z > 0
    if static_first is not None:
        visible &= static_first[pixel[:, 1], pixel[:, 0]]
    rays = np.column_stack((points_px, np.ones(len(points_px)))) @ np.linalg.inv(K).T
    moved = (rays * z[:, None]) @ T_second_first[:3, :3].T + T_second_first[:3, 3]
    z_second = moved[:, 2]
    visible &= z_second > MIN_DEPTH_M
    projected = moved @ K.T
    second = projected[:, :2] / np.where(visible, z_second, 1.0)[:, None]
    visible &= inside(second, *depth_second.shape)
    landed = np.rint(second[visible]).astype(np.int64)
    seen = depth_second[landed[:, 1], landed[:, 0]]
    visible[visible] = np.abs(seen - z_second[visible]) <= tolerance * z_second[visible]
    return second, visible


def boxes_mask(boxes: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """H×W bool, True outside every box (x0, y0, x1, y1 pixels)."""
    static = np.ones(hw, bool)
    for x0, y0, x1, y1 in np.asarray(boxes, np.float64).reshape(-1, 4):
        static[max(int(np.floor(y0)), 0):int(np.ceil(y1)) + 1, max(int(np.floor(x0)), 0):int(np.ceil(x1)) + 1] = False
    return static


VIEW_KINDS = ("stereo", "temporal")


@dataclass(frozen=True)
class Views:
    """Two grey views of a sequence rendered with depth and what relates them: the pose T_second_first of the
    second camera from the first, their intrinsics K, exact depths (metres, 0 = sky) and the static pixels of
    each (None for a stereo pair: one instant, so moving objects are where the pose puts them)."""

    first: np.ndarray
    second: np.ndarray
    depth_first: np.ndarray
    depth_second: np.ndarray
    K: np.ndarray
    T_second_first: np.ndarray
    static_first: np.ndarray | None
    static_second: np.ndarray | None

    def carry(self, points_px: np.ndarray, backward: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """transfer_points from the first view to the second (or back): positions and visibility flags."""
        if backward:
            return transfer_points(points_px, self.depth_second, self.K, invert_transform(self.T_second_first),
                                   self.depth_first, self.static_second)
        return transfer_points(points_px, self.depth_first, self.K, self.T_second_first, self.depth_second,
                               self.static_first)


def check_views(sequence: KittiSequence, kind: str) -> None:
    """Raise unless the sequence can make `kind` ('stereo' or 'temporal') views."""
    if kind not in VIEW_KINDS:
        raise ValueError(f"view kind must be one of {VIEW_KINDS}, got {kind!r}")
    if not sequence.has_depth:
        raise DatasetError(f"{sequence.path}: no depth_0/ and depth_1/ for {kind} pairs; render it with "
                           "`kitti_synth --depth`")
    if kind == "stereo" and not (sequence.has_stereo and sequence.camera.is_stereo):
        raise DatasetError(f"{sequence.path}: stereo pairs need image_1/ and a P1 with a baseline")
    if kind == "temporal" and (sequence.poses is None or len(sequence) < 2):
        raise DatasetError(f"{sequence.path}: temporal pairs need poses/{sequence.name}.txt and at least 2 frames")


def sequence_views(sequence: KittiSequence, i: int, kind: str, other: int | None = None) -> Views:
    """Frame i's left view with its right view ('stereo') or with the left view of frame `other` ('temporal');
    check_views first. Moving objects are masked by the boxes of their labels."""
    K, depth_first = sequence.camera.K, sequence.depth(i, 0)
    if kind == "stereo":
        T_second_first = np.eye(4)
        T_second_first[0, 3] = -sequence.camera.baseline_m
        return Views(sequence.image(i, 0), sequence.image(i, 1), depth_first, sequence.depth(i, 1), K,
                     T_second_first, None, None)
    assert sequence.poses is not None and other is not None  # check_views; temporal pairs name the other frame
    hw = depth_first.shape

    def static(frame: int) -> np.ndarray:
        return boxes_mask(np.array([label.box for label in sequence.labels(frame) if label.moving]), hw)

    return Views(sequence.image(i, 0), sequence.image(other, 0), depth_first, sequence.depth(other, 0), K,
                 invert_transform(sequence.poses[other]) @ sequence.poses[i], static(i), static(other))
