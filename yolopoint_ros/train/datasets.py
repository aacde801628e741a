"""Training samples: image tensors and keypoint maps, photometric noise, mosaic, and the warped pairs of `joint`.

Every random choice of item p comes from the generator seeded by (seed, p), so a run is reproducible and a
resumed run draws the same samples it would have drawn.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.data.kitti import KittiSequence
from yolopoint_ros.errors import DatasetError
from yolopoint_ros.geometry import warp_points
from yolopoint_ros.train.homographies import (
    DEFAULT_HOMOGRAPHY,
    HomographyConfig,
    inside,
    sample_homography,
    valid_mask,
    warp_image,
)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm")
MIN_BOX_PX = 2.0  # boxes cut thinner than this by a crop are dropped
MIN_BOX_KEPT = 0.2  # ... and so are boxes that keep less than this fraction of their area
# Crops are taken at this range of scales of the original image (unless that would not cover the crop). Scaling
# every image down to cover the crop made KITTI-size objects ~0.7x as large in training as in the full-size
# frames the frontend sees.
SCALE_JITTER = (0.7, 1.3)


def image_to_tensor(image: np.ndarray) -> torch.Tensor:
    """uint8 H×W (grey) or H×W×3 (BGR) -> 3×H×W float32 in [0,1], BGR as the network expects."""
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float() / 255.0


def keypoint_map(points_px: np.ndarray, hw: tuple[int, int]) -> torch.Tensor:
    """K×2 (u, v) points -> H×W float32 map, 1 at each point's nearest pixel."""
    label = torch.zeros(hw, dtype=torch.float32)
    points = np.rint(points_px[inside(points_px, *hw)]).astype(np.int64)
    label[points[:, 1], points[:, 0]] = 1.0
    return label


def photometric_augment(rng: np.random.Generator, image: np.ndarray) -> np.ndarray:
    """Random brightness, contrast, Gaussian noise and blur of a uint8 image (its geometry is unchanged)."""
    out = image.astype(np.float32)
    out = (out - out.mean()) * rng.uniform(0.7, 1.3) + out.mean() + rng.uniform(-40, 40)
    if rng.random() < 0.5:
        sigma = rng.uniform(0.3, 1.2)
        out = cv2.GaussianBlur(out, (0, 0), sigma)
    out += rng.normal(0, rng.uniform(0, 8), out.shape).astype(np.float32)
    return np.clip(out, 0, 255).astype(np.uint8)


def read_image(path: str | os.PathLike) -> np.ndarray:
    """An image file as uint8 BGR H×W×3 (grey files are repeated into three channels)."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DatasetError(f"{path}: cannot be read as an image (corrupt or unsupported); remove or replace it")
    return image


def list_images(folder: str | os.PathLike) -> list[Path]:
    """The image files of a folder, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: image folder not found; pass a folder of {'/'.join(IMAGE_SUFFIXES)} files")
    images = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not images:
        raise DatasetError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)}); point it at the image files")
    return images


# ------------------------------------------------------------------------------------------------ sources


@dataclass(frozen=True)
class Sample:
    """One labelled training image: BGR uint8, keypoints K×2 (u, v), boxes M×5 (class_id, x0, y0, x1, y1) px."""

    image: np.ndarray
    points_px: np.ndarray
    boxes: np.ndarray


def read_points(path: Path) -> np.ndarray:
    """The pseudo ground truth `points` (K×2 (u, v)) of one image, as written by `yolopoint_train export`."""
    if not path.is_file():
        raise DatasetError(f"{path}: keypoint labels missing; run `yolopoint_train export` over these images first")
    with np.load(path) as data:
        points = np.asarray(data["points"], np.float32)
    if points.ndim != 2 or points.shape[1] != 2:
        raise DatasetError(f"{path}: `points` must be K×2 (u, v), got {points.shape}; export the image again")
    return points


def read_yolo_labels(path: Path, width: int, height: int, num_classes: int) -> np.ndarray:
    """A YOLO/KITTI-YOLO label file (`class cx cy w h`, normalised) -> M×5 pixel boxes; no file = no objects."""
    if not path.is_file():
        return np.zeros((0, 5), np.float32)
    rows = []
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        try:
            class_id, cx, cy, w, h = int(fields[0]), *(float(v) for v in fields[1:5])
        except (ValueError, TypeError) as exc:
            raise DatasetError(f"{path}:{line_no}: expected 'class cx cy w h' (normalised), got {line!r}") from exc
        if len(fields) != 5 or not 0 <= class_id < num_classes:
            raise DatasetError(f"{path}:{line_no}: need 5 fields and a class id in 0..{num_classes - 1}: {line!r}")
        rows.append([class_id, (cx - w / 2) * width, (cy - h / 2) * height, (cx + w / 2) * width,
                     (cy + h / 2) * height])
    return np.array(rows, np.float32).reshape(-1, 5)


class FolderSource:
    """Images of a folder, keypoints from `points_dir/<stem>.npz`, optional YOLO labels `labels_dir/<stem>.txt`."""

    def __init__(self, images_dir: str | os.PathLike, points_dir: str | os.PathLike,
                 labels_dir: str | os.PathLike | None = None, num_classes: int = len(KITTI_CLASSES)):
        self.images = list_images(images_dir)
        self.points_dir = Path(points_dir)
        self.labels_dir = Path(labels_dir) if labels_dir is not None else None
        self.num_classes = num_classes

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, i: int) -> Sample:
        path = self.images[i]
        image = read_image(path)
        boxes = np.zeros((0, 5), np.float32)
        if self.labels_dir is not None:
            boxes = read_yolo_labels(self.labels_dir / f"{path.stem}.txt", image.shape[1], image.shape[0],
                                     self.num_classes)
        return Sample(image, read_points(self.points_dir / f"{path.stem}.npz"), boxes)


class KittiSource:
    """Left images of a KITTI-layout sequence with its object labels (KITTI_CLASSES) and exported keypoints."""

    def __init__(self, seq_dir: str | os.PathLike, points_dir: str | os.PathLike):
        self.sequence = KittiSequence(seq_dir)
        self.points_dir = Path(points_dir)

    def __len__(self) -> int:
        return len(self.sequence)

    def __getitem__(self, i: int) -> Sample:
        image = self.sequence.image(i, 0)
        boxes = self.sequence.gt_boxes(i)
        boxes_cls = np.concatenate((boxes[:, 5:6], boxes[:, :4]), axis=1).astype(np.float32)
        return Sample(np.repeat(image[:, :, None], 3, axis=2) if image.ndim == 2 else image,
                      read_points(self.points_dir / f"{self.sequence.image_path(i, 0).stem}.npz"), boxes_cls)


# ------------------------------------------------------------------------------------------ geometry helpers


def _clip_to_region(points_px: np.ndarray, boxes: np.ndarray,
                    region: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The points inside region (x0, y0, x1, y1) and the boxes clipped to it, without the ones a cut ruined."""
    x0, y0, x1, y1 = region
    keep = (points_px[:, 0] >= x0) & (points_px[:, 0] <= x1 - 1) & (points_px[:, 1] >= y0) & (points_px[:, 1] <= y1 - 1)
    clipped = boxes.copy()
    clipped[:, [1, 3]] = clipped[:, [1, 3]].clip(x0, x1)
    clipped[:, [2, 4]] = clipped[:, [2, 4]].clip(y0, y1)
    w, h = clipped[:, 3] - clipped[:, 1], clipped[:, 4] - clipped[:, 2]
    area = (boxes[:, 3] - boxes[:, 1]) * (boxes[:, 4] - boxes[:, 2])
    ok = (w > MIN_BOX_PX) & (h > MIN_BOX_PX) & (w * h >= MIN_BOX_KEPT * np.maximum(area, 1e-9))
    return points_px[keep], clipped[ok]


def random_crop(rng: np.random.Generator, sample: Sample, out_hw: tuple[int, int]) -> Sample:
    """Scale the image by a random factor around 1 (SCALE_JITTER), at least enough to cover out_hw (no padding,
    which would make false keypoints), and crop at random: objects keep about the size they have at inference."""
    h, w = sample.image.shape[:2]
    scale = max(out_hw[0] / h, out_hw[1] / w, rng.uniform(*SCALE_JITTER))
    resized = cv2.resize(sample.image, (max(out_hw[1], round(w * scale)), max(out_hw[0], round(h * scale))),
                         interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    sy, sx = resized.shape[0] - out_hw[0], resized.shape[1] - out_hw[1]
    top, left = int(rng.integers(0, sy + 1)), int(rng.integers(0, sx + 1))
    scale_xy = np.array([resized.shape[1] / w, resized.shape[0] / h])
    # Exact per-axis factors (round() moved them a little); points are pixel centres, boxes pixel edges.
    points = (sample.points_px + 0.5) * scale_xy - 0.5 - [left, top]
    boxes = sample.boxes.copy()
    boxes[:, 1:] = boxes[:, 1:] * np.tile(scale_xy, 2) - [left, top, left, top]
    image = resized[top:top + out_hw[0], left:left + out_hw[1]]
    return Sample(image, *_clip_to_region(points, boxes, (0, 0, out_hw[1], out_hw[0])))


def mosaic(rng: np.random.Generator, samples: Sequence[Sample], out_hw: tuple[int, int]) -> Sample:
    """Four samples around a random centre, each scaled to cover its quadrant: no padding anywhere."""
    out_h, out_w = out_hw
    xc, yc = int(rng.uniform(0.3, 0.7) * out_w), int(rng.uniform(0.3, 0.7) * out_h)
    canvas = np.zeros((out_h, out_w, 3), np.uint8)
    quadrants = [(0, 0, xc, yc), (xc, 0, out_w, yc), (0, yc, xc, out_h), (xc, yc, out_w, out_h)]
    points, boxes = [], []
    for sample, (x0, y0, x1, y1) in zip(samples, quadrants, strict=True):
        tile = random_crop(rng, sample, (y1 - y0, x1 - x0))
        canvas[y0:y1, x0:x1] = tile.image
        # A tile's crop already dropped what falls outside it: shifting it into place is all that is left.
        points.append(tile.points_px + [x0, y0])
        boxes.append(tile.boxes + np.array([0, x0, y0, x0, y0], np.float32))
    return Sample(canvas, np.concatenate(points), np.concatenate(boxes))


# ------------------------------------------------------------------------------------------------ pairs


def permuted_index(position: int, length: int, seed: int) -> int:
    """The item at global draw `position`: a fresh permutation of the source each pass over it."""
    epoch, offset = divmod(position, length)
    return int(np.random.default_rng([seed, epoch, 7]).permutation(length)[offset])


class PairDataset(torch.utils.data.Dataset):
    """Image pairs related by a known random homography, with keypoint labels on both and boxes on the first.

    Item p (any integer >= 0; pass a step-based sampler) holds `image`, `warped` (3×H×W), `H` (3×3
    H_warped_image), `keypoint_map`, `warped_keypoint_map`, `valid_mask`, `warped_valid_mask` (H×W) and
    `boxes` (M×5: class_id, x_min, y_min, x_max, y_max pixels of the first image).
    """

    def __init__(self, source: Sequence[Sample], out_hw: tuple[int, int], seed: int = 0, mosaic_prob: float = 0.5,
                 homography: HomographyConfig = DEFAULT_HOMOGRAPHY, photometric: bool = True):
        if len(source) == 0:
            raise DatasetError("joint training source has no images; check --images/--kitti")
        self.source, self.out_hw, self.seed, self.mosaic_prob = source, out_hw, seed, mosaic_prob
        self.homography, self.photometric = homography, photometric

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, position: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng([self.seed, position])
        first = self.source[permuted_index(position, len(self.source), self.seed)]
        if rng.random() < self.mosaic_prob:
            others = [self.source[int(i)] for i in rng.integers(0, len(self.source), 3)]
            sample = mosaic(rng, [first, *others], self.out_hw)
        else:
            sample = random_crop(rng, first, self.out_hw)
        hw = self.out_hw
        H = sample_homography(rng, *hw, self.homography)
        warped = warp_image(sample.image, H, hw)
        warped_points = warp_points(sample.points_px, H)
        image_a, image_b = sample.image, warped
        if self.photometric:
            image_a, image_b = photometric_augment(rng, image_a), photometric_augment(rng, image_b)
        return {
            "image": image_to_tensor(image_a), "warped": image_to_tensor(image_b),
            "H": torch.from_numpy(H).float(),
            "keypoint_map": keypoint_map(sample.points_px, hw),
            "warped_keypoint_map": keypoint_map(warped_points, hw),
            "valid_mask": torch.ones(hw),
            "warped_valid_mask": torch.from_numpy(valid_mask(hw, H, hw, erode_px=2).astype(np.float32)),
            "boxes": torch.from_numpy(sample.boxes.astype(np.float32)),
        }


def collate(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Stack the tensors of a batch; boxes become one T×6 `targets` table (image index, class_id, cx, cy, w, h px)."""
    batch = {k: torch.stack([item[k] for item in items]) for k in items[0] if k != "boxes"}
    if "boxes" in items[0]:
        rows = []
        for index, item in enumerate(items):
            b = item["boxes"]
            xywh = torch.stack(((b[:, 1] + b[:, 3]) / 2, (b[:, 2] + b[:, 4]) / 2,
                                b[:, 3] - b[:, 1], b[:, 4] - b[:, 2]), 1)
            rows.append(torch.cat((torch.full((len(b), 1), float(index)), b[:, :1], xywh), 1))
        batch["targets"] = torch.cat(rows)
    return batch
