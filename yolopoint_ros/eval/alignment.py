"""Umeyama least-squares alignment of estimated positions onto ground truth: SE(3), or Sim(3) for mono."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from yolopoint_ros.errors import ConfigError, DatasetError

ALIGNMENTS = ("se3", "sim3")


@dataclass(frozen=True)
class Similarity:
    """x_target = scale * rotation @ x_source + translation (scale is 1 for a rigid SE(3) alignment)."""

    rotation: np.ndarray
    translation: np.ndarray
    scale: float

    def apply_to_points(self, points_xyz: np.ndarray) -> np.ndarray:
        """N×3 source points -> N×3 target points."""
        return self.scale * points_xyz @ self.rotation.T + self.translation

    def apply_to_poses(self, poses: np.ndarray) -> np.ndarray:
        """N×4×4 T_source_cam -> T_target_cam; the scale acts on positions only, so rotations stay rotations."""
        aligned = np.array(poses, dtype=float, copy=True)
        aligned[:, :3, :3] = self.rotation @ aligned[:, :3, :3]
        aligned[:, :3, 3] = self.apply_to_points(aligned[:, :3, 3])
        return aligned


def umeyama_alignment(source_xyz: np.ndarray, target_xyz: np.ndarray, align: str) -> Similarity:
    """The similarity minimising sum |target - (s R source + t)|² (Umeyama 1991); align is 'se3' or 'sim3'."""
    if align not in ALIGNMENTS:
        raise ConfigError(f"alignment {align!r} is unknown: use one of {', '.join(ALIGNMENTS)}")
    source_mean = source_xyz.mean(axis=0)
    target_mean = target_xyz.mean(axis=0)
    source_centred = source_xyz - source_mean
    target_centred = target_xyz - target_mean
    covariance = target_centred.T @ source_centred / len(source_xyz)
    u, singular_values, vt = np.linalg.svd(covariance)
    # Flip the weakest axis when the best orthogonal fit is a reflection, so the result is a rotation.
    signs = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        signs[2] = -1.0
    rotation = (u * signs) @ vt
    scale = 1.0
    if align == "sim3":
        source_variance = float(np.mean(np.sum(source_centred**2, axis=1)))
        if source_variance < 1e-12:
            raise DatasetError("estimated trajectory does not move, so its Sim(3) scale is undefined: use --align se3")
        scale = float(np.sum(singular_values * signs) / source_variance)
    translation = target_mean - scale * rotation @ source_mean
    return Similarity(rotation=rotation, translation=translation, scale=scale)
