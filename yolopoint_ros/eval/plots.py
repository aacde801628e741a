"""PNG figures: one odometry evaluation (top view of both trajectories, errors over distance); a landmark map."""

from __future__ import annotations

import os

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from yolopoint_ros.data.atomic import atomic_path
from yolopoint_ros.eval.odometry import ALIGNMENT_NAMES, OdometryEvaluation


def plot_evaluation(evaluation: OdometryEvaluation, path: str | os.PathLike, title: str = "") -> None:
    """Write a PNG: x–z top view, position error over distance, devkit t_rel per segment length (atomic)."""
    summary = evaluation.summary()
    alignment = ALIGNMENT_NAMES[evaluation.alignment]
    # A bare Figure with an Agg canvas: no pyplot, so no global backend state and no display needed.
    figure = Figure(figsize=(16, 5.5), layout="constrained")
    FigureCanvasAgg(figure)
    top, error, segments = figure.subplots(1, 3, width_ratios=(1.2, 1, 1))

    gt_xyz = evaluation.gt_poses[:, :3, 3]
    est_xyz = evaluation.est_aligned_poses[:, :3, 3]
    top.plot(gt_xyz[:, 0], gt_xyz[:, 2], color="black", linewidth=1.5, label="ground truth")
    top.plot(est_xyz[:, 0], est_xyz[:, 2], color="tab:red", linewidth=1.2, label=f"estimate ({alignment}-aligned)")
    top.plot(gt_xyz[0, 0], gt_xyz[0, 2], "o", color="tab:green", label="start")
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x [m] (camera right)")
    top.set_ylabel("z [m] (camera forward)")
    top.set_title("Top view (x–z plane of the first camera)")
    top.legend(loc="best")
    top.grid(True, alpha=0.3)

    error.plot(evaluation.distances_m, evaluation.position_errors_m, color="tab:red")
    error.set_xlabel("distance travelled along ground truth [m]")
    error.set_ylabel("position error [m]")
    error.set_title(f"Position error after {alignment} alignment (ATE RMSE {summary['ate_rmse_m']:.3f} m)")
    error.grid(True, alpha=0.3)

    by_length = summary["errors_by_segment_length"]
    if by_length:
        lengths = [entry["length_m"] for entry in by_length]
        segments.plot(lengths, [entry["t_rel_percent"] for entry in by_length], "o-", color="tab:blue")
        segments.set_title(f"KITTI devkit t_rel per segment length (mean {summary['t_rel_percent']:.2f} %)")
        segments.set_xticks(lengths)
    else:
        segments.text(0.5, 0.5, "trajectory too short\nfor any segment", ha="center", va="center")
        segments.set_title("KITTI devkit t_rel")
    segments.set_xlabel("segment length [m]")
    segments.set_ylabel("translation error t_rel [%]")
    segments.set_ylim(bottom=0)
    segments.grid(True, alpha=0.3)

    if title:
        figure.suptitle(title)
    with atomic_path(path, suffix=".png") as tmp:
        figure.savefig(tmp, dpi=100, format="png")


def plot_landmark_map(points_xyz: np.ndarray, trajectory_xyz: np.ndarray, path: str | os.PathLike,
                      title: str = "") -> None:
    """Write a PNG top view of map points and the camera path in a REP-103 frame (x forward, y left, z up): x up
    the page and y increasing to the left, so a car driving forward goes up and its left is on the left (atomic)."""
    figure = Figure(figsize=(8, 8), layout="constrained")
    FigureCanvasAgg(figure)
    top = figure.subplots()
    if len(points_xyz):
        cloud = top.scatter(points_xyz[:, 1], points_xyz[:, 0], c=points_xyz[:, 2], s=2, cmap="viridis",
                            label=f"map points ({len(points_xyz)})")
        figure.colorbar(cloud, ax=top, label="z [m] (up)", shrink=0.8)
    if len(trajectory_xyz):
        top.plot(trajectory_xyz[:, 1], trajectory_xyz[:, 0], color="tab:red", linewidth=1.5, label="camera path")
        top.plot(trajectory_xyz[0, 1], trajectory_xyz[0, 0], "o", color="tab:green", label="start")
    top.invert_xaxis()
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("y [m] (left, increasing to the left)")
    top.set_ylabel("x [m] (forward)")
    top.set_title(title or "Landmark map, top view")
    if len(points_xyz) or len(trajectory_xyz):
        top.legend(loc="best")
    top.grid(True, alpha=0.3)
    with atomic_path(path, suffix=".png") as tmp:
        figure.savefig(tmp, dpi=100, format="png")
