"""What limits stereo VO accuracy, measured per frontend on the same frames of a `kitti_synth --depth` sequence
against its exact depth and poses: keypoint count and spread, the localisation of keypoints and of the matches
PnP uses, stereo disparity error, temporal match precision, PnP inliers, the per-frame pose error and t_rel.

    python bench/stereo_keypoints.py SYNTH/sequences/00 [MORE] [--frontend yolopoint --frontend orb]
        [--yolopoint subpixel=none] [--vo ratio_test=0.9] [--json out.json]

Stereo VO as `vo_offline` runs it (boxes from the model). Per frame, on static surfaces (a 5×5 neighbourhood of one
depth, off moving objects): a temporal match (two keypoints of one track) is correct when the previous keypoint,
carried by its true depth and the true motion, lands within 3 px of the current one, and its localisation error
is that distance (two detections' errors together); the disparity error is that of the triangulated points
against the true depth; the detector's own localisation is the distance from a left keypoint carried into the
right image (or the next frame) to the nearest keypoint detected there, among those within 2 px. Spread is the
fraction of the 8×24 cells of OrbFrontend's bucket grid that hold a keypoint (or a PnP inlier).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Sequence

import cv2
import numpy as np

from yolopoint_ros.data.kitti import KittiSequence
from yolopoint_ros.errors import ConfigError
from yolopoint_ros.eval.odometry import evaluate
from yolopoint_ros.eval.trajectory_metrics import rotation_angle_rad
from yolopoint_ros.features.base import Features, Frontend
from yolopoint_ros.features.factory import make_frontend
from yolopoint_ros.features.yolopoint_config import parse_settings
from yolopoint_ros.geometry import invert_transform
from yolopoint_ros.tools.vo_offline import kitti_frame, parse_frames
from yolopoint_ros.train.correspondence import boxes_mask, transfer_points
from yolopoint_ros.vo.config import VOConfig
from yolopoint_ros.vo.odometry import VisualOdometry

GRID = (8, 24)  # OrbFrontend's bucket grid (rows, columns)
CORRECT_PX = 3.0  # a temporal match within this is correct
NEAREST_PX = 2.0  # a detector's nearest keypoint within this counts for its localisation


class RecordingFrontend:
    """A frontend that keeps what its last `detect` returned (the VO does not hand out the right image's)."""

    def __init__(self, frontend: Frontend):
        self.frontend, self.name, self.class_names = frontend, frontend.name, frontend.class_names
        self.last: list[Features] = []

    def detect(self, images: list[np.ndarray], boxes: Sequence[bool] | None = None) -> list[Features]:
        self.last = self.frontend.detect(images, boxes)
        return self.last


def grid_occupancy(points_px: np.ndarray, hw: tuple[int, int]) -> float:
    """Fraction of the GRID cells over an hw image that hold at least one point."""
    rows = np.clip((points_px[:, 1] * GRID[0] / hw[0]).astype(np.int64), 0, GRID[0] - 1)
    cols = np.clip((points_px[:, 0] * GRID[1] / hw[1]).astype(np.int64), 0, GRID[1] - 1)
    return len(np.unique(rows * GRID[1] + cols)) / (GRID[0] * GRID[1])


def depth_on_surfaces(depth: np.ndarray, points_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(depth at each rounded pixel, whether its 5×5 neighbourhood is one surface: no sky, no depth edge)."""
    h, w = depth.shape
    u = np.clip(np.rint(points_px[:, 0]).astype(np.int64), 2, w - 3)
    v = np.clip(np.rint(points_px[:, 1]).astype(np.int64), 2, h - 3)
    steps = np.arange(-2, 3)
    patch = depth[v[:, None, None] + steps[None, :, None], u[:, None, None] + steps[None, None, :]]
    low, high = patch.min(axis=(1, 2)), patch.max(axis=(1, 2))
    return depth[v, u], (low > 0) & (high <= 1.02 * low)


def nearest_distances(points_px: np.ndarray, others_px: np.ndarray) -> np.ndarray:
    """Distance from each point to its nearest neighbour among `others_px`."""
    if len(points_px) == 0 or len(others_px) == 0:
        return np.zeros(0)
    matches = cv2.BFMatcher(cv2.NORM_L2).match(np.float32(points_px), np.float32(others_px))
    return np.array([m.distance for m in matches])


def measure(sequence: KittiSequence, frontend: Frontend, config: VOConfig | None = None) -> dict:
    """Run stereo VO over the sequence and measure it against the ground truth: medians per frame (counts,
    spread, errors) and over all points (localisation, disparity), the per-frame pose error and t_rel."""
    recorder = RecordingFrontend(frontend)
    vo = VisualOdometry(recorder, sequence.camera, config or VOConfig())
    camera = sequence.camera
    focal_baseline = camera.fx * camera.baseline_m
    T_right_left = np.eye(4)
    T_right_left[0, 3] = -camera.baseline_m
    frames: dict[str, list[float]] = {k: [] for k in ("keypoints", "stereo_points", "matches", "inliers",
                                                      "spread", "inlier_spread", "precision", "t_err_m", "r_err_deg",
                                                      "scale")}
    points: dict[str, list[np.ndarray]] = {k: [] for k in ("disparity", "match", "inlier", "stereo_nearest",
                                                           "temporal_nearest")}
    poses, previous = [], None
    for i in range(len(sequence)):
        result = vo.process(kitti_frame(sequence, i))
        poses.append(result.T_world_cam)
        hw = sequence.image(i, 0).shape[:2]
        depth, depth_right = sequence.depth(i, 0), sequence.depth(i, 1)
        static = boxes_mask(np.array([label.box for label in sequence.labels(i) if label.moving]), hw)
        keypoints = result.features.keypoints_px.astype(np.float64)
        frames["keypoints"].append(len(keypoints))
        frames["spread"].append(grid_occupancy(keypoints, hw))
        frames["inlier_spread"].append(grid_occupancy(keypoints[result.inlier_mask], hw))
        triangulated = np.isfinite(result.points_cam[:, 2])
        frames["stereo_points"].append(int(triangulated.sum()))
        z_true, surface = depth_on_surfaces(depth, keypoints[triangulated])
        disparity_true = focal_baseline / np.where(z_true > 0, z_true, 1.0)
        disparity = focal_baseline / result.points_cam[triangulated, 2]
        points["disparity"].append((disparity - disparity_true)[surface])
        carried, visible = transfer_points(keypoints, depth, camera.K, T_right_left, depth_right)
        visible &= depth_on_surfaces(depth, keypoints)[1]
        nearest = nearest_distances(carried[visible], recorder.last[1].keypoints_px)
        points["stereo_nearest"].append(nearest[nearest <= NEAREST_PX])
        if previous is not None:
            prev_result, prev_depth, prev_static = previous
            T_prev_cur = invert_transform(sequence.poses[i - 1]) @ sequence.poses[i]
            frames["t_err_m"].append(float(np.linalg.norm(result.T_prev_cam[:3, 3] - T_prev_cur[:3, 3])))
            frames["r_err_deg"].append(
                float(np.degrees(rotation_angle_rad(T_prev_cur[:3, :3].T @ result.T_prev_cam[:3, :3]))))
            true_length = float(np.linalg.norm(T_prev_cur[:3, 3]))
            if true_length > 0.1:
                frames["scale"].append(float(np.linalg.norm(result.T_prev_cam[:3, 3])) / true_length)
            prev_keypoints = prev_result.features.keypoints_px.astype(np.float64)
            moved, seen = transfer_points(prev_keypoints, prev_depth, camera.K, invert_transform(T_prev_cur), depth,
                                          prev_static)
            seen &= depth_on_surfaces(prev_depth, prev_keypoints)[1]
            _, index_prev, index_cur = np.intersect1d(prev_result.track_ids, result.track_ids, return_indices=True)
            frames["matches"].append(len(index_cur))
            frames["inliers"].append(result.num_inliers)
            checked = seen[index_prev]
            error = np.linalg.norm(moved[index_prev] - keypoints[index_cur], axis=1)[checked]
            if len(error):
                frames["precision"].append(float(np.mean(error <= CORRECT_PX)))
            points["match"].append(error[error <= CORRECT_PX])
            points["inlier"].append(error[result.inlier_mask[index_cur][checked]])
            nearest = nearest_distances(moved[seen], keypoints)
            points["temporal_nearest"].append(nearest[nearest <= NEAREST_PX])
        previous = (result, depth, static)
    odometry = evaluate(sequence.poses[:len(poses)], np.array(poses))
    every = {k: np.concatenate(v) if v else np.zeros(0) for k, v in points.items()}
    return {
        "frames": len(poses), "t_rel_percent": odometry["t_rel_percent"],
        "r_rel_deg_per_100m": odometry["r_rel_deg_per_100m"], "ate_m": odometry["ate_rmse_m"],
        **{f"{k}_median": float(np.median(frames[k])) for k in ("keypoints", "stereo_points", "matches", "inliers",
                                                                 "spread", "inlier_spread")},
        "match_precision": float(np.mean(frames["precision"])),
        "match_localisation_px": float(np.median(every["match"])),
        "inlier_localisation_px": float(np.median(every["inlier"])),
        "stereo_nearest_px": float(np.median(every["stereo_nearest"])),
        "temporal_nearest_px": float(np.median(every["temporal_nearest"])),
        "disparity_error_px": float(np.median(np.abs(every["disparity"]))),
        "disparity_bias_px": float(np.mean(every["disparity"][np.abs(every["disparity"]) <= 1.0])),
        "disparity_outliers": float(np.mean(np.abs(every["disparity"]) > 1.0)),
        "step_scale_median": float(np.median(frames["scale"])),
        "step_t_err_median_m": float(np.median(frames["t_err_m"])),
        "step_r_err_median_deg": float(np.median(frames["r_err_deg"])),
    }


COLUMNS = (("t_rel_percent", "t_rel %"), ("keypoints_median", "kp"), ("spread_median", "spread"),
           ("stereo_points_median", "stereo"), ("disparity_error_px", "disp px"),
           ("disparity_bias_px", "disp bias px"), ("matches_median", "matches"), ("match_precision", "prec"),
           ("match_localisation_px", "match px"), ("inliers_median", "inliers"),
           ("inlier_spread_median", "inl spread"), ("inlier_localisation_px", "inl px"),
           ("stereo_nearest_px", "det L-R px"), ("temporal_nearest_px", "det t px"),
           ("step_t_err_median_m", "step m"), ("step_r_err_median_deg", "step deg"),
           ("step_scale_median", "step scale"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sequences", nargs="+", help="kitti_synth --depth sequence folders (<root>/sequences/XX)")
    parser.add_argument("--frontend", action="append", choices=("yolopoint", "orb", "sift"),
                        help="repeat for more rows (default: yolopoint and orb)")
    parser.add_argument("--weights", help="YOLOPoint checkpoint (default: the bundled one)")
    parser.add_argument("--yolopoint", action="append", metavar="NAME=VALUE", help="a YOLOPoint setting")
    parser.add_argument("--vo", action="append", default=[], metavar="NAME=VALUE", help="a VOConfig field")
    parser.add_argument("--frames", help="A:B, the frames to run (default: all)")
    parser.add_argument("--json", help="write every row to this file")
    args = parser.parse_args(argv)
    try:
        overrides = parse_settings(args.vo, dataclasses.asdict(VOConfig()), "--vo")
    except ConfigError as exc:
        parser.error(str(exc))
    config = VOConfig(**overrides)
    rows = []
    for name in args.frontend or ["yolopoint", "orb"]:
        frontend = make_frontend(name, args.weights, yolopoint_settings=parse_settings(args.yolopoint)
                                 if name == "yolopoint" else None)
        for path in args.sequences:
            rows.append({"frontend": name, "sequence": path, **measure(KittiSequence(path, parse_frames(args.frames)),
                                                                        frontend, config)})
            print(f"{name:10s} {path}: " + ", ".join(f"{label} {rows[-1][key]:.3g}" for key, label in COLUMNS),
                  flush=True)
    if args.json:
        with open(args.json, "w") as file:
            json.dump({"yolopoint": args.yolopoint, "vo": overrides, "rows": rows}, file, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
