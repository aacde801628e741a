"""Frontends: image -> Features (keypoints, scores, descriptors, boxes)."""

from yolopoint_ros.features.base import Features, Frontend

__all__ = ["Features", "Frontend"]
