"""Training samples: image tensors and keypoint maps, photometric noise, mosaic, and the warped pairs of `joint`.

Every random choice of item p comes from the generator seeded by (seed, p), so a run is reproducible and a
resumed run draws the same samples it would have drawn.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from yolopoint_ros.classes import IGNORED_REGION, KITTI_CLASSES
from yolopoint_ros.data.coco import read_instances
from yolopoint_ros.data.image_file import read_image_file
from yolopoint_ros.data.kitti import KittiSequence
from yolopoint_ros.data.kitti_object import object_split_folders, read_object_labels
from yolopoint_ros.data.text import finite_numbers, numbered_lines
from yolopoint_ros.errors import DatasetError
from yolopoint_ros.geometry import warp_points
from yolopoint_ros.train.correspondence import (
    VIEW_KINDS,
    Views,
    check_views,
    homography_correspondence,
    pixel_grid,
    sequence_views,
)
from yolopoint_ros.train.homographies import (
    DEFAULT_HOMOGRAPHY,
    HomographyConfig,
    erode_mask,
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
    image = read_image_file(path, cv2.IMREAD_COLOR)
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
    """One labelled training image: BGR uint8, keypoints K×2 (u, v), boxes M×5 (class_id, x0, y0, x1, y1) px;
    class_id IGNORED_REGION marks a region the detector is neither rewarded nor penalised for (KITTI DontCare)."""

    image: np.ndarray
    points_px: np.ndarray
    boxes: np.ndarray


def read_points(path: Path) -> np.ndarray:
    """The pseudo ground truth `points` (K×2 (u, v)) of one image, as written by `yolopoint_train export`."""
    if not path.is_file():
        raise DatasetError(f"{path}: keypoint labels missing; run `yolopoint_train export` over these images first")
    try:
        with np.load(path) as data:
            points = np.asarray(data["points"], np.float32)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        reason = f"{type(exc).__name__}: {str(exc).split('.')[0]}"
        raise DatasetError(f"{path}: not a keypoint file of `yolopoint_train export` ({reason}); export the image "
                           "again") from exc
    if points.ndim != 2 or points.shape[1] != 2:
        raise DatasetError(f"{path}: `points` must be K×2 (u, v), got {points.shape}; export the image again")
    return points


def read_yolo_labels(path: Path, width: int, height: int, num_classes: int) -> np.ndarray:
    """A YOLO/KITTI-YOLO label file (`class cx cy w h`, normalised) -> M×5 pixel boxes; no file = no objects."""
    if not path.is_file():
        return np.zeros((0, 5), np.float32)
    rows = []
    for line_no, line in numbered_lines(path, "a YOLO label file: lines 'class cx cy w h' (normalised)"):
        fields = line.split()
        where = f"{path}:{line_no}"
        cx, cy, w, h = finite_numbers(fields[1:], where, 4, "'class cx cy w h' (normalised)")
        if not fields[0].isdigit() or not 0 <= int(fields[0]) < num_classes:
            raise DatasetError(f"{where}: the class id {fields[0]!r} must be an integer in 0..{num_classes - 1}")
        class_id = int(fields[0])
        rows.append([class_id, (cx - w / 2) * width, (cy - h / 2) * height, (cx + w / 2) * width,
                     (cy + h / 2) * height])
    return np.array(rows, np.float32).reshape(-1, 5)


class LabelledImages:
    """Images with the keypoints `export` wrote for them (`points_dir/<stem>.npz`) and boxes (`boxes`)."""

    def __init__(self, images: Sequence[Path], points_dir: str | os.PathLike):
        self.images = list(images)
        self.points_dir = Path(points_dir)

    def __len__(self) -> int:
        return len(self.images)

    def boxes(self, i: int, image: np.ndarray) -> np.ndarray:
        """M×5 (class_id, x0, y0, x1, y1) pixel boxes of image i (class_id IGNORED_REGION: an ignored region)."""
        return np.zeros((0, 5), np.float32)

    def class_ids(self, i: int) -> np.ndarray:
        """The class ids of image i's boxes (IGNORED_REGION included), read without the image."""
        return np.zeros(0, np.float32)

    def __getitem__(self, i: int) -> Sample:
        path = self.images[i]
        image = read_image(path)
        return Sample(image, read_points(self.points_dir / f"{path.stem}.npz"), self.boxes(i, image))


class FolderSource(LabelledImages):
    """Images of a folder, keypoints from `points_dir/<stem>.npz`, optional YOLO labels `labels_dir/<stem>.txt`."""

    def __init__(self, images_dir: str | os.PathLike, points_dir: str | os.PathLike,
                 labels_dir: str | os.PathLike | None = None, num_classes: int = len(KITTI_CLASSES)):
        super().__init__(list_images(images_dir), points_dir)
        self.labels_dir = Path(labels_dir) if labels_dir is not None else None
        self.num_classes = num_classes

    def boxes(self, i: int, image: np.ndarray) -> np.ndarray:
        if self.labels_dir is None:
            return super().boxes(i, image)
        return read_yolo_labels(self.labels_dir / f"{self.images[i].stem}.txt", image.shape[1], image.shape[0],
                                self.num_classes)

    def class_ids(self, i: int) -> np.ndarray:
        if self.labels_dir is None:
            return super().class_ids(i)
        return read_yolo_labels(self.labels_dir / f"{self.images[i].stem}.txt", 1, 1, self.num_classes)[:, 0]


class CocoSource(LabelledImages):
    """A COCO 2017 split: `<root>/<split>/` images, `<root>/annotations/instances_<split>.json` boxes and class
    list (crowd regions ignored), keypoints exported into `points_dir`."""

    def __init__(self, root: str | os.PathLike, split: str, points_dir: str | os.PathLike):
        root = Path(root)
        self.instances = read_instances(root / "annotations" / f"instances_{split}.json")
        images_dir = root / split
        super().__init__([images_dir / entry.file_name for entry in self.instances.images], points_dir)
        missing = [path for path in self.images if not path.is_file()]
        if missing:
            raise DatasetError(f"{missing[0]}: image of the annotation file not found ({len(missing)} of "
                               f"{len(self.images)} missing); unpack {split}.zip into {images_dir}")
        if not self.images:
            raise DatasetError(f"{root / 'annotations' / f'instances_{split}.json'}: no images listed")

    @property
    def names(self) -> tuple[str, ...]:
        return self.instances.names

    def boxes(self, i: int, image: np.ndarray) -> np.ndarray:
        entry = self.instances.images[i]
        if image.shape[:2] != (entry.height, entry.width):
            raise DatasetError(f"{self.images[i]}: {image.shape[1]}×{image.shape[0]} px, but the annotation file "
                               f"says {entry.width}×{entry.height}; the image does not belong to these annotations")
        return entry.boxes

    def class_ids(self, i: int) -> np.ndarray:
        return self.instances.images[i].boxes[:, 0]


class KittiObjectSource(LabelledImages):
    """The KITTI object detection benchmark's `training` folder: `image_2/NNNNNN.png` and `label_2/NNNNNN.txt`
    (KITTI_CLASSES; DontCare and Person_sitting ignored regions), keypoints exported into `points_dir`."""

    def __init__(self, split_dir: str | os.PathLike, points_dir: str | os.PathLike):
        images_dir, labels_dir = object_split_folders(split_dir)
        super().__init__(list_images(images_dir), points_dir)
        self.labels = [read_object_labels(labels_dir / f"{path.stem}.txt") for path in self.images]

    def boxes(self, i: int, image: np.ndarray) -> np.ndarray:
        return self.labels[i]

    def class_ids(self, i: int) -> np.ndarray:
        return self.labels[i][:, 0]


class KittiSource:
    """Left images of KITTI-layout sequences with their object labels (KITTI_CLASSES) and exported keypoints,
    one `points` folder per sequence; with depth (`kitti_synth --depth`) also stereo and temporal view pairs."""

    def __init__(self, seq_dirs: Sequence[str | os.PathLike], points_dirs: Sequence[str | os.PathLike]):
        if len(seq_dirs) != len(points_dirs):
            raise DatasetError(f"--points: give one folder per --kitti sequence ({len(seq_dirs)}), "
                               f"got {len(points_dirs)}")
        self.sequences = [KittiSequence(seq) for seq in seq_dirs]
        self.points_dirs = [Path(p) for p in points_dirs]
        self._starts = np.cumsum([0] + [len(seq) for seq in self.sequences])

    def __len__(self) -> int:
        return int(self._starts[-1])

    def _locate(self, i: int) -> tuple[int, int]:
        which = int(np.searchsorted(self._starts, i, side="right")) - 1
        return which, i - int(self._starts[which])

    def _sample(self, which: int, i: int, image: np.ndarray | None = None) -> Sample:
        """Frame i of sequence `which`; `image` is its left image when the caller has already read it."""
        sequence = self.sequences[which]
        image = sequence.image(i, 0) if image is None else image
        boxes = sequence.gt_boxes(i)
        boxes_cls = np.concatenate((boxes[:, 5:6], boxes[:, :4]), axis=1).astype(np.float32)
        return Sample(np.repeat(image[:, :, None], 3, axis=2) if image.ndim == 2 else image,
                      read_points(self.points_dirs[which] / f"{sequence.image_path(i, 0).stem}.npz"), boxes_cls)

    def __getitem__(self, i: int) -> Sample:
        return self._sample(*self._locate(i))

    def class_ids(self, i: int) -> np.ndarray:
        which, local = self._locate(i)
        return self.sequences[which].gt_boxes(local)[:, 5]

    def check_view_pairs(self, kind: str) -> None:
        """Raise unless every sequence can make `kind` ('stereo' or 'temporal') pairs."""
        for sequence in self.sequences:
            check_views(sequence, kind)

    def view_pair(self, i: int, kind: str, rng: np.random.Generator, max_gap: int = 2) -> tuple[Sample, Views]:
        """Item i with the right view of the same frame ('stereo') or the left view up to max_gap frames earlier
        or later ('temporal')."""
        which, local = self._locate(i)
        sequence = self.sequences[which]
        other = None
        if kind == "temporal":
            gaps = [g for g in range(-max_gap, max_gap + 1) if g != 0 and 0 <= local + g < len(sequence)]
            other = local + int(rng.choice(gaps))
        views = sequence_views(sequence, local, kind, other)
        return self._sample(which, local, views.first), views


def class_counts(source: LabelledImages | KittiSource, num_classes: int) -> np.ndarray:
    """Boxes per class over every image of a training source (ignored regions left out), from its labels alone."""
    ids = np.concatenate([source.class_ids(i) for i in range(len(source))] or [np.zeros(0)]).astype(np.int64)
    return np.bincount(ids[ids != IGNORED_REGION], minlength=num_classes)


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


@dataclass(frozen=True)
class CropWindow:
    """An image scaled by scale_xy (per axis, exact after rounding the size) and cut at (left, top) to out_hw."""

    scale_xy: np.ndarray
    size_wh: tuple[int, int]
    left: int
    top: int
    out_hw: tuple[int, int]

    def image(self, image: np.ndarray) -> np.ndarray:
        shrink = self.scale_xy[0] < 1
        resized = cv2.resize(image, self.size_wh, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        return resized[self.top:self.top + self.out_hw[0], self.left:self.left + self.out_hw[1]]

    def to_crop(self, points_px: np.ndarray) -> np.ndarray:
        """Original pixels -> crop pixels (pixel centres scale about the image corner)."""
        return (points_px + 0.5) * self.scale_xy - 0.5 - [self.left, self.top]

    def to_original(self, points_px: np.ndarray) -> np.ndarray:
        return (points_px + [self.left, self.top] + 0.5) / self.scale_xy - 0.5


def sample_window(rng: np.random.Generator, image_hw: tuple[int, int], out_hw: tuple[int, int]) -> CropWindow:
    """A random factor around 1 (SCALE_JITTER), at least enough to cover out_hw (no padding, which would make
    false keypoints), and a random cut: objects keep about the size they have at inference."""
    h, w = image_hw
    scale = max(out_hw[0] / h, out_hw[1] / w, rng.uniform(*SCALE_JITTER))
    size_wh = (max(out_hw[1], round(w * scale)), max(out_hw[0], round(h * scale)))
    top = int(rng.integers(0, size_wh[1] - out_hw[0] + 1))
    left = int(rng.integers(0, size_wh[0] - out_hw[1] + 1))
    return CropWindow(np.array([size_wh[0] / w, size_wh[1] / h]), size_wh, left, top, out_hw)


def crop(window: CropWindow, sample: Sample) -> Sample:
    """The sample seen through a crop window: points and boxes moved, the ones the cut ruined dropped."""
    boxes = sample.boxes.copy()
    boxes[:, 1:] = boxes[:, 1:] * np.tile(window.scale_xy, 2) - [window.left, window.top, window.left, window.top]
    out_h, out_w = window.out_hw
    return Sample(window.image(sample.image), *_clip_to_region(window.to_crop(sample.points_px), boxes,
                                                                (0, 0, out_w, out_h)))


def random_crop(rng: np.random.Generator, sample: Sample, out_hw: tuple[int, int]) -> Sample:
    """The sample through a random crop window (sample_window)."""
    return crop(sample_window(rng, sample.image.shape[:2], out_hw), sample)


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
    """Image pairs related by a known warp, with keypoint labels on both and boxes on the first.

    Each item is, with the given probabilities, a stereo pair or a temporal pair of views of the synthetic
    world (source: a KittiSource with depth; correspondences from depth and pose), or else an image and its
    warp by a random homography (first image possibly a mosaic). The second image's keypoint labels are the
    first image's, carried over by the correspondence; its valid mask holds the pixels seen in the first.

    Item p (any integer >= 0; pass a step-based sampler) holds `image`, `warped` (3×H×W), `correspondence`
    (H×W×2: each first-image pixel's (u, v) in the second), `correspondence_valid`, `keypoint_map`,
    `warped_keypoint_map`, `valid_mask`, `warped_valid_mask` (H×W) and `boxes` (M×5: class_id, x_min, y_min,
    x_max, y_max pixels of the first image).
    """

    def __init__(self, source: Sequence[Sample], out_hw: tuple[int, int], seed: int = 0, mosaic_prob: float = 0.5,
                 homography: HomographyConfig = DEFAULT_HOMOGRAPHY, photometric: bool = True,
                 stereo_prob: float = 0.0, temporal_prob: float = 0.0, max_gap: int = 2):
        if len(source) == 0:
            raise DatasetError("joint training source has no images; check --images/--kitti")
        if stereo_prob < 0 or temporal_prob < 0 or stereo_prob + temporal_prob > 1:
            raise DatasetError(f"--stereo {stereo_prob} and --temporal {temporal_prob}: probabilities summing to <= 1")
        for kind, prob in zip(VIEW_KINDS, (stereo_prob, temporal_prob), strict=True):
            if prob > 0:
                if not isinstance(source, KittiSource):
                    raise DatasetError(f"--{kind} pairs come from --kitti sequences rendered with depth, not --images")
                source.check_view_pairs(kind)
        self.source, self.out_hw, self.seed, self.mosaic_prob = source, out_hw, seed, mosaic_prob
        self.homography, self.photometric = homography, photometric
        self.view_probs, self.max_gap = (stereo_prob, temporal_prob), max_gap

    def __len__(self) -> int:
        return len(self.source)

    def __getitem__(self, position: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng([self.seed, position])
        index = permuted_index(position, len(self.source), self.seed)
        draw = rng.random() if sum(self.view_probs) > 0 else 1.0
        if draw < sum(self.view_probs):
            kind = "stereo" if draw < self.view_probs[0] else "temporal"
            assert isinstance(self.source, KittiSource)  # __init__
            item = self._view_pair(rng, *self.source.view_pair(index, kind, rng, self.max_gap))
        else:
            item = self._homography_pair(rng, index)
        first, second = item.pop("first_bgr"), item.pop("second_bgr")
        if self.photometric:
            first, second = photometric_augment(rng, first), photometric_augment(rng, second)
        return {"image": image_to_tensor(first), "warped": image_to_tensor(second),
                **{k: torch.from_numpy(v) for k, v in item.items()}}

    def _homography_pair(self, rng: np.random.Generator, index: int) -> dict[str, np.ndarray]:
        first = self.source[index]
        if rng.random() < self.mosaic_prob:
            others = [self.source[int(i)] for i in rng.integers(0, len(self.source), 3)]
            sample = mosaic(rng, [first, *others], self.out_hw)
        else:
            sample = random_crop(rng, first, self.out_hw)
        hw = self.out_hw
        H = sample_homography(rng, *hw, self.homography)
        warped_valid = valid_mask(hw, H, hw, erode_px=2)
        correspondence, visible = homography_correspondence(H, hw, warped_valid)
        return {"first_bgr": sample.image, "second_bgr": warp_image(sample.image, H, hw),
                "correspondence": correspondence, "correspondence_valid": visible.astype(np.float32),
                "keypoint_map": keypoint_map(sample.points_px, hw).numpy(),
                "warped_keypoint_map": keypoint_map(warp_points(sample.points_px, H), hw).numpy(),
                "valid_mask": np.ones(hw, np.float32), "warped_valid_mask": warped_valid.astype(np.float32),
                "boxes": sample.boxes.astype(np.float32)}

    def _view_pair(self, rng: np.random.Generator, sample: Sample, views: Views) -> dict[str, np.ndarray]:
        """Both views through one crop window; every point carried over by depth and pose, then into the crop."""
        hw = self.out_hw
        window = sample_window(rng, sample.image.shape[:2], hw)
        first = crop(window, sample)

        def carry(points_crop: np.ndarray, backward: bool = False) -> tuple[np.ndarray, np.ndarray]:
            moved, visible = views.carry(window.to_original(points_crop), backward)
            moved = window.to_crop(moved)
            return moved, visible & inside(moved, *hw)

        grid = pixel_grid(hw)
        correspondence, visible = carry(grid)
        points, points_visible = carry(first.points_px)
        _, seen_in_first = carry(grid, backward=True)
        # Cells at an occlusion or sky edge are left out of L_det,warp: a label on such an edge may not carry over.
        warped_valid = erode_mask(seen_in_first.reshape(hw).astype(np.uint8), 1)
        return {"first_bgr": first.image, "second_bgr": window.image(views.second),
                "correspondence": correspondence.reshape(*hw, 2).astype(np.float32),
                "correspondence_valid": visible.reshape(hw).astype(np.float32),
                "keypoint_map": keypoint_map(first.points_px, hw).numpy(),
                "warped_keypoint_map": keypoint_map(points[points_visible], hw).numpy(),
                "valid_mask": np.ones(hw, np.float32), "warped_valid_mask": warped_valid.astype(np.float32),
                "boxes": first.boxes.astype(np.float32)}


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
