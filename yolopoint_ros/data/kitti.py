"""KITTI odometry folders: calib/times/labels files, the validating sequence reader and the writer.

Layout: <root>/sequences/XX/{image_0..image_3}/NNNNNN.png, calib.txt, times.txt, labels/NNNNNN.txt (ours),
optional depth_0/, depth_1/NNNNNN.png (ours, the KITTI depth benchmark's encoding: uint16 metres × 256,
0 = no surface), and ground truth at <root>/poses/XX.txt.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from yolopoint_ros.camera import Camera
from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.data.atomic import atomic_path
from yolopoint_ros.data.image_file import read_image_file, write_image_file
from yolopoint_ros.data.poses import read_poses, write_poses
from yolopoint_ros.data.text import finite_numbers, numbered_lines
from yolopoint_ros.errors import DatasetError

PROJECTION_KEYS = ("P0", "P1", "P2", "P3")
REQUIRED_PROJECTIONS = ("P0", "P1")
IMAGE_FOLDERS = ("image_0", "image_1", "image_2", "image_3")
# Where kitti_to_bag's stamps start by default: KITTI's odometry drives were recorded in autumn 2011. (A stamp of
# 0 reads as 1970 in Foxglove and as "the latest" in tf2.)
KITTI_EPOCH_S = 1_317_600_000.0  # 2011-10-03 00:00:00 UTC
LABEL_FOLDER = "labels"
DEPTH_FOLDERS = ("depth_0", "depth_1")  # per-pixel depth of cameras 0 and 1 (also that of 2 and 3: same viewpoints)
DEPTH_SCALE = 256.0  # uint16 value per metre, as in the KITTI depth benchmark
CALIB_FORMAT = "lines 'P0: 12 numbers' ... 'P3: 12 numbers'"
LABEL_FORMAT = "class_name track_id moving x_min y_min x_max y_max"


def image_name(index: int) -> str:
    """KITTI file stem of frame `index` ('000042')."""
    return f"{index:06d}"


# ---------------------------------------------------------------------------------------------- calib


def read_calib(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read the P0..P3 projections (3×4) of a KITTI calib.txt; other keys (Tr:) are ignored."""
    path = Path(path)
    projections: dict[str, np.ndarray] = {}
    for line_no, line in numbered_lines(path, f"a KITTI calib.txt ({CALIB_FORMAT})"):
        key, sep, rest = line.partition(":")
        key = key.strip()
        if sep and key in PROJECTION_KEYS:
            values = finite_numbers(rest.split(), f"{path}:{line_no}", 12, f"{key}: a 3×4 projection")
            projections[key] = np.array(values, dtype=np.float64).reshape(3, 4)
    missing = [k for k in REQUIRED_PROJECTIONS if k not in projections]
    if missing:
        raise DatasetError(
            f"{path}: missing {', '.join(missing)}; a KITTI calib.txt needs 'P0:' and 'P1:' lines of 12 numbers"
        )
    return projections


def write_calib(path: str | os.PathLike, projections: Mapping[str, np.ndarray]) -> None:
    """Write 3×4 projections as KITTI calib.txt lines ('P0: ...'), atomically."""
    lines = []
    for key, P in projections.items():
        P = np.asarray(P, dtype=np.float64)
        if P.shape != (3, 4) or not np.all(np.isfinite(P)):
            raise ValueError(f"projection {key} must be a finite 3×4 matrix, got shape {P.shape}")
        lines.append(f"{key}: " + " ".join(f"{v:.12e}" for v in P.reshape(-1)) + "\n")
    with atomic_path(path) as tmp:
        tmp.write_text("".join(lines))


# ---------------------------------------------------------------------------------------------- times


def read_times(path: str | os.PathLike) -> np.ndarray:
    """Read times.txt (seconds, one per line) into a float64 array."""
    path = Path(path)
    what = "a KITTI times.txt (one timestamp in seconds per line)"
    times = [finite_numbers(line.split(), f"{path}:{line_no}", 1, "seconds, one per line")[0]
             for line_no, line in numbered_lines(path, what)]
    return np.asarray(times, dtype=np.float64)


def write_times(path: str | os.PathLike, times_s: Sequence[float] | np.ndarray) -> None:
    """Write times.txt in KITTI's format (seconds, %e), atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text("".join(f"{t:.6e}\n" for t in np.asarray(times_s, dtype=np.float64)))


# --------------------------------------------------------------------------------------------- labels


@dataclass(frozen=True)
class ObjectLabel:
    """One object in one frame: box (x_min, y_min, x_max, y_max) in image_0 pixels; moving = moves in the world."""

    track_id: int
    class_name: str
    moving: bool
    box: tuple[float, float, float, float]


def read_labels(path: str | os.PathLike) -> list[ObjectLabel]:
    """Read one labels/NNNNNN.txt: lines `class_name track_id moving x_min y_min x_max y_max`."""
    path = Path(path)
    labels = []
    for line_no, line in numbered_lines(path, f"a label file, one line per object: {LABEL_FORMAT} "
                                              "(every frame needs one; an empty file = no objects)"):
        fields = line.split()
        where = f"{path}:{line_no}"
        if len(fields) != 7:
            raise DatasetError(f"{where}: {len(fields)} values, expected 7: {LABEL_FORMAT}")
        class_name = fields[0]
        if class_name not in KITTI_CLASSES:
            raise DatasetError(f"{where}: unknown class {class_name!r}; use one of {', '.join(KITTI_CLASSES)}")
        try:
            track_id, moving = int(fields[1]), int(fields[2])
        except ValueError as exc:
            raise DatasetError(f"{where}: {exc}; track_id and moving are integers ({LABEL_FORMAT})") from exc
        if moving not in (0, 1):
            raise DatasetError(f"{where}: moving must be 0 or 1, got {moving}")
        box = tuple(finite_numbers(fields[3:], where, 4, "the box x_min y_min x_max y_max in pixels"))
        if box[0] > box[2] or box[1] > box[3]:
            raise DatasetError(f"{where}: box {box} must have x_min <= x_max and y_min <= y_max")
        labels.append(ObjectLabel(track_id, class_name, bool(moving), box))  # type: ignore[arg-type]
    return labels


def format_label(label: ObjectLabel) -> str:
    """One label line without the newline."""
    return f"{label.class_name} {label.track_id} {int(label.moving)} " + " ".join(f"{v:.3f}" for v in label.box)


def write_labels(path: str | os.PathLike, labels: Sequence[ObjectLabel]) -> None:
    """Write one frame's labels (empty file = no objects), atomically."""
    for label in labels:
        if label.class_name not in KITTI_CLASSES:
            raise ValueError(f"label class {label.class_name!r} is not one of {KITTI_CLASSES}")
    with atomic_path(path) as tmp:
        tmp.write_text("".join(format_label(label) + "\n" for label in labels))


def labels_to_boxes(labels: Sequence[ObjectLabel]) -> np.ndarray:
    """M×6 float32 boxes like Features.boxes: score 1.0, class_id = index in KITTI_CLASSES."""
    boxes = np.zeros((len(labels), 6), np.float32)
    for row, label in zip(boxes, labels, strict=True):
        row[:4] = label.box
        row[4] = 1.0
        row[5] = KITTI_CLASSES.index(label.class_name)
    return boxes


# ------------------------------------------------------------------------------------------- sequence


def _numbered_pngs(folder: Path) -> int:
    """Count NNNNNN.png files in `folder`, requiring 000000..N-1 without gaps and no empty files."""
    numbers = {}
    with os.scandir(folder) as entries:
        for entry in entries:
            stem, ext = os.path.splitext(entry.name)
            if ext.lower() == ".png" and stem.isdigit():
                numbers[int(stem)] = entry
    if not numbers:
        raise DatasetError(f"{folder}: no NNNNNN.png images; expected 000000.png, 000001.png, ...")
    count = max(numbers) + 1
    if len(numbers) != count:
        first_gap = min(set(range(count)) - set(numbers))
        raise DatasetError(
            f"{folder / (image_name(first_gap) + '.png')}: missing image in the numbered run 000000..{count - 1:06d}; "
            "restore it or renumber the images without gaps"
        )
    for number, entry in sorted(numbers.items()):
        if entry.stat().st_size == 0:
            raise DatasetError(f"{folder / entry.name}: empty image file (frame {number}); re-extract or re-render it")
    return count


class KittiSequence:
    """One validated KITTI odometry sequence folder (<root>/sequences/XX), optionally cut to `frames`.

    Indices of every accessor run over the selected frames (0..len-1); Frame.index is the frame number in
    the whole sequence. `poses` keep the file's world frame (the first frame of the whole sequence).
    """

    def __init__(self, seq_dir: str | os.PathLike, frames: slice | None = None):
        self.path = Path(seq_dir)
        self.name = self.path.name
        if not self.path.is_dir():
            raise DatasetError(
                f"{self.path}: sequence folder not found; expected <root>/sequences/XX with image_0/, image_1/, "
                "calib.txt and times.txt"
            )
        left = self.path / "image_0"
        if not left.is_dir():
            raise DatasetError(f"{left}: folder missing; a KITTI sequence needs image_0/ (and image_1/ for stereo)")
        count = _numbered_pngs(left)
        self._folders: dict[int, Path] = {0: left}
        self._image_sizes: dict[int, tuple[int, int]] = {}  # (height, width) per camera pair
        for cam in (1, 2, 3):
            folder = self.path / IMAGE_FOLDERS[cam]
            if folder.is_dir():
                other = _numbered_pngs(folder)
                if other != count:
                    raise DatasetError(
                        f"{folder}: {other} images but image_0/ has {count}; every camera needs the same frames"
                    )
                self._folders[cam] = folder

        self.calib = read_calib(self.path / "calib.txt")
        all_times = read_times(self.path / "times.txt")
        if len(all_times) < count:
            raise DatasetError(
                f"{self.path / 'times.txt'}: {len(all_times)} timestamps for {count} images; "
                "it needs one line per image"
            )

        self._numbers = range(count)[frames] if frames is not None else range(count)
        if len(self._numbers) == 0:
            raise DatasetError(f"{self.path}: frames {frames} select no frame of the {count} images")
        self.times: np.ndarray = all_times[list(self._numbers)]

        height, width = self.image(0, 0).shape[:2]
        self.camera: Camera = Camera.from_projections(self.calib["P0"], self.calib["P1"], width, height)
        self.color_camera: Camera | None = None
        if 2 in self._folders and "P2" in self.calib:
            h2, w2 = self.image(0, 2).shape[:2]
            self.color_camera = Camera.from_projections(self.calib["P2"], self.calib.get("P3"), w2, h2)

        self._labels_dir = self.path / LABEL_FOLDER
        self.poses_path: Path | None = self.path.parent.parent / "poses" / f"{self.name}.txt"
        self.poses: np.ndarray | None = None
        if self.poses_path.is_file():
            all_poses = read_poses(self.poses_path)
            if len(all_poses) < count:
                raise DatasetError(
                    f"{self.poses_path}: {len(all_poses)} poses for {count} images; it needs one pose per image"
                )
            self.poses = all_poses[list(self._numbers)]
        else:
            self.poses_path = None

    def __len__(self) -> int:
        return len(self._numbers)

    @property
    def has_labels(self) -> bool:
        return self._labels_dir.is_dir()

    @property
    def has_stereo(self) -> bool:
        return 1 in self._folders

    @property
    def has_depth(self) -> bool:
        return all((self.path / folder).is_dir() for folder in DEPTH_FOLDERS)

    def frame_number(self, i: int) -> int:
        """Frame number in the whole sequence of selected frame i."""
        return self._numbers[i]

    def image_path(self, i: int, cam: int = 0) -> Path:
        if cam not in (0, 1, 2, 3):
            raise ValueError(f"camera index must be 0..3, got {cam}")
        if cam not in self._folders:
            raise DatasetError(f"{self.path / IMAGE_FOLDERS[cam]}: folder missing; camera {cam} is not recorded")
        return self._folders[cam] / f"{image_name(self._numbers[i])}.png"

    def image(self, i: int, cam: int = 0) -> np.ndarray:
        """uint8 H×W for cameras 0/1, H×W×3 BGR for cameras 2/3."""
        path = self.image_path(i, cam)
        flags = cv2.IMREAD_GRAYSCALE if cam in (0, 1) else cv2.IMREAD_COLOR
        image = read_image_file(path, flags)
        if image is None:
            raise DatasetError(f"{path}: cannot be read as an image (corrupt or not a PNG); re-extract it")
        # One size per camera pair (gray 0/1, colour 2/3): the first image read sets it.
        size = self._image_sizes.setdefault(cam // 2, image.shape[:2])
        if image.shape[:2] != size:
            raise DatasetError(f"{path}: {image.shape[1]}x{image.shape[0]} pixels, but the sequence's images of "
                               f"cameras {cam // 2 * 2}/{cam // 2 * 2 + 1} are {size[1]}x{size[0]}; re-extract it")
        return image

    def depth(self, i: int, cam: int = 0) -> np.ndarray:
        """float32 H×W depth in metres of camera 0 or 1 at selected frame i (0 = no surface, e.g. sky)."""
        if cam not in (0, 1):
            raise ValueError(f"depth is recorded for cameras 0 and 1, got {cam}")
        path = self.path / DEPTH_FOLDERS[cam] / f"{image_name(self._numbers[i])}.png"
        if not path.is_file():
            raise DatasetError(f"{path}: depth missing; render the sequence with `kitti_synth --depth`")
        depth = read_image_file(path)
        if depth is None or depth.dtype != np.uint16 or depth.shape != (self.camera.height, self.camera.width):
            raise DatasetError(f"{path}: not a {self.camera.width}x{self.camera.height} uint16 depth PNG; "
                               "render it again with `kitti_synth --depth`")
        return depth.astype(np.float32) / DEPTH_SCALE

    def labels(self, i: int) -> list[ObjectLabel]:
        """Our per-frame object labels; [] when the sequence has no labels folder."""
        if not self.has_labels:
            return []
        return read_labels(self._labels_dir / f"{image_name(self._numbers[i])}.txt")

    def gt_boxes(self, i: int) -> np.ndarray:
        """M×6 float32 ground-truth boxes (score 1.0, class_id in KITTI_CLASSES) of selected frame i."""
        return labels_to_boxes(self.labels(i))


# --------------------------------------------------------------------------------------------- writer


class KittiWriter:
    """Writes one sequence of a KITTI-layout folder; every file is complete or absent (write, then rename)."""

    def __init__(self, root: str | os.PathLike, sequence: str):
        self.root = Path(root)
        self.sequence = sequence
        self.path = self.root / "sequences" / sequence
        self.path.mkdir(parents=True, exist_ok=True)

    def write_image(self, index: int, cam: int, image: np.ndarray) -> Path:
        """image_{cam}/NNNNNN.png from a uint8 H×W or H×W×3 BGR array."""
        if image.dtype != np.uint8:
            raise ValueError(f"image for camera {cam} frame {index} must be uint8, got {image.dtype}")
        target = self.path / IMAGE_FOLDERS[cam] / f"{image_name(index)}.png"
        with atomic_path(target) as tmp:
            # Fast settings (run-length, level 1): encoding time would dominate synthetic rendering otherwise.
            params = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
            write_image_file(tmp, image, params)
        return target

    def write_depth(self, index: int, cam: int, depth_m: np.ndarray) -> Path:
        """depth_{cam}/NNNNNN.png from float metres (0 = no surface): uint16, DEPTH_SCALE per metre, rounded."""
        target = self.path / DEPTH_FOLDERS[cam] / f"{image_name(index)}.png"
        encoded = np.rint(np.clip(depth_m, 0.0, np.iinfo(np.uint16).max / DEPTH_SCALE) * DEPTH_SCALE)
        with atomic_path(target) as tmp:
            write_image_file(tmp, encoded.astype(np.uint16), [cv2.IMWRITE_PNG_COMPRESSION, 1])
        return target

    def write_labels(self, index: int, labels: Sequence[ObjectLabel]) -> Path:
        target = self.path / LABEL_FOLDER / f"{image_name(index)}.txt"
        write_labels(target, labels)
        return target

    def write_calib(self, projections: Mapping[str, np.ndarray]) -> Path:
        target = self.path / "calib.txt"
        write_calib(target, projections)
        return target

    def write_times(self, times_s: Sequence[float] | np.ndarray) -> Path:
        target = self.path / "times.txt"
        write_times(target, times_s)
        return target

    def write_poses(self, poses: np.ndarray) -> Path:
        """<root>/poses/XX.txt, N×4×4 T_world_cam0."""
        target = self.root / "poses" / f"{self.sequence}.txt"
        write_poses(target, poses)
        return target
