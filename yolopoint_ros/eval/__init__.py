"""Evaluation: KITTI odometry metrics (devkit t_rel/r_rel, ATE, RPE) and their plots, HPatches, detection AP."""

from yolopoint_ros.eval.odometry import evaluate

__all__ = ["evaluate"]
