"""Homographic adaptation: average the detector's heatmap over random warps of an image into pseudo ground truth.

`yolopoint_train export` writes one `<stem>.npz` per image with `points` (K×2 float32 (u, v) original-image
pixels) and `scores` (K float32), best first, which `joint` reads as keypoint labels.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from yolopoint_ros.data.atomic import atomic_path
from yolopoint_ros.features.postprocess import extract_keypoints, keypoint_heatmap
from yolopoint_ros.model import YOLOPoint
from yolopoint_ros.train.datasets import image_to_tensor, list_images, read_image
from yolopoint_ros.train.distributed import SINGLE_PROCESS, Processes
from yolopoint_ros.train.homographies import HomographyConfig, sample_homography, valid_mask, warp_image

STRIDE = 32


@dataclass(frozen=True)
class ExportConfig:
    """Homographic adaptation settings (SuperPoint: 100 homographies, threshold 0.015, NMS 4)."""

    num_homographies: int = 100
    detection_threshold: float = 0.015
    nms_radius: int = 4
    remove_borders: int = 4
    max_keypoints: int = -1
    batch: int = 16
    homography: HomographyConfig = field(default_factory=HomographyConfig)


def network_size(height: int, width: int) -> tuple[int, int]:
    """The nearest sides that are multiples of the network stride (at least one stride)."""
    return max(STRIDE, round(height / STRIDE) * STRIDE), max(STRIDE, round(width / STRIDE) * STRIDE)


@torch.no_grad()
def adapted_heatmap(model: YOLOPoint, image: np.ndarray, config: ExportConfig, rng: np.random.Generator,
                    device: str | torch.device = "cpu") -> np.ndarray:
    """H×W heatmap of `image` (sides multiples of 32) averaged over the identity and num_homographies−1 warps.

    Each warped heatmap is mapped back and counted only where its warp saw the image.
    """
    hw = image.shape[:2]
    homographies = [np.eye(3)] + [sample_homography(rng, *hw, config.homography)
                                  for _ in range(config.num_homographies - 1)]
    total = np.zeros(hw, np.float32)
    count = np.zeros(hw, np.float32)
    model.eval()
    for start in range(0, len(homographies), config.batch):
        chunk = homographies[start:start + config.batch]
        batch = torch.stack([image_to_tensor(warp_image(image, H, hw)) for H in chunk]).to(device)
        heatmaps = keypoint_heatmap(model(batch)["semi"]).cpu().numpy()
        for heatmap, H in zip(heatmaps, chunk, strict=True):
            H_inverse = np.linalg.inv(H)
            total += warp_image(heatmap, H_inverse, hw)
            count += valid_mask(hw, H_inverse, hw)
    return total / np.maximum(count, 1.0)


def homographic_adaptation(model: YOLOPoint, image: np.ndarray, config: ExportConfig, rng: np.random.Generator,
                           device: str | torch.device = "cpu") -> tuple[np.ndarray, np.ndarray]:
    """Pseudo ground-truth keypoints of a uint8 image of any size: (K×2 (u, v) image pixels, K scores).

    The image is resized to the nearest multiples of 32 for the network and the points scaled back.
    """
    height, width = image.shape[:2]
    net_h, net_w = network_size(height, width)
    resized = cv2.resize(image, (net_w, net_h), interpolation=cv2.INTER_AREA) if (net_h, net_w) != (height, width) \
        else image
    heatmap = torch.from_numpy(adapted_heatmap(model, resized, config, rng, device))
    (points, scores), = extract_keypoints(heatmap[None], config.nms_radius, config.detection_threshold,
                                          config.remove_borders, config.max_keypoints)
    scale = np.array([width / net_w, height / net_h], np.float32)
    # Pixel centres: input pixel u covers original [u·s, (u+1)·s), its centre is (u + 0.5)·s − 0.5.
    points_px = (points.numpy() + 0.5) * scale - 0.5
    return points_px.astype(np.float32), scores.numpy().astype(np.float32)


def export_folder(model: YOLOPoint, images_dir: str | os.PathLike, out_dir: str | os.PathLike, config: ExportConfig,
                  seed: int = 0, device: str | torch.device = "cpu",
                  on_image: Callable[[int, int, Path, int], None] | None = None,
                  processes: Processes = SINGLE_PROCESS) -> int:
    """Write `<stem>.npz` (points, scores) for every image of a folder; returns the number of images.

    Image i uses the generator seeded by (seed, i), so an interrupted export can be rerun for the rest
    (images whose .npz exists are skipped), and under torchrun process r takes images r, r + N, r + 2N, ...
    of the N processes with the same result. `on_image(i, n, path, keypoints)` reports progress.
    """
    images = list_images(images_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model.to(device)
    for i, path in enumerate(images):
        if i % processes.world_size != processes.rank:
            continue
        target = out / f"{path.stem}.npz"
        if target.exists():
            continue
        points, scores = homographic_adaptation(model, read_image(path), config, np.random.default_rng([seed, i]),
                                                device)
        with atomic_path(target) as tmp:
            np.savez(tmp, points=points, scores=scores)
        if on_image is not None:
            on_image(i, len(images), path, len(points))
    return len(images)
