"""KITTI object detection labels (`training/label_2/NNNNNN.txt` beside `training/image_2/NNNNNN.png`).

A line is `type truncated occluded alpha x_min y_min x_max y_max height width length x y z rotation_y`
(+ `score` in result files). The seven KITTI_CLASSES are objects; `DontCare` regions, and `Person_sitting`
(which KITTI's evaluation neither counts nor penalises as a Pedestrian), are ignored regions.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from yolopoint_ros.classes import IGNORED_REGION, KITTI_CLASSES
from yolopoint_ros.data.text import numbered_lines
from yolopoint_ros.errors import DatasetError

IGNORED_TYPES = ("DontCare", "Person_sitting")
IMAGE_FOLDER, LABEL_FOLDER = "image_2", "label_2"


def read_object_labels(path: str | os.PathLike) -> np.ndarray:
    """One label_2 file -> M×5 float32 (class_id, x_min, y_min, x_max, y_max) pixels; class_id IGNORED_REGION for
    DontCare and Person_sitting. A missing or malformed file is a DatasetError naming the file and the line."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: KITTI label file not found (every image_2 image needs its label_2 .txt)")
    rows = []
    for line_no, line in numbered_lines(path, "a KITTI object label file (15 fields per line)"):
        fields = line.split()
        where = f"{path}:{line_no}"
        if len(fields) not in (15, 16):
            raise DatasetError(f"{where}: {len(fields)} fields; KITTI object labels have 15 ('type truncated "
                               "occluded alpha x_min y_min x_max y_max h w l x y z rotation_y', + score)")
        kind = fields[0]
        if kind not in KITTI_CLASSES and kind not in IGNORED_TYPES:
            raise DatasetError(f"{where}: unknown type {kind!r}; KITTI has {', '.join(KITTI_CLASSES + IGNORED_TYPES)}")
        try:
            x0, y0, x1, y1 = (float(v) for v in fields[4:8])
            [float(v) for v in fields[1:4] + fields[8:]]
        except ValueError as exc:
            raise DatasetError(f"{where}: {exc}; every field after the type is a number") from exc
        if not np.all(np.isfinite([x0, y0, x1, y1])) or x0 > x1 or y0 > y1:
            raise DatasetError(f"{where}: box ({x0}, {y0}, {x1}, {y1}) must be finite with x_min <= x_max, "
                               "y_min <= y_max")
        rows.append([IGNORED_REGION if kind in IGNORED_TYPES else KITTI_CLASSES.index(kind), x0, y0, x1, y1])
    return np.array(rows, np.float32).reshape(-1, 5)


def object_split_folders(split_dir: str | os.PathLike) -> tuple[Path, Path]:
    """(image_2, label_2) of a KITTI object split folder such as `data_object/training`."""
    split_dir = Path(split_dir)
    images, labels = split_dir / IMAGE_FOLDER, split_dir / LABEL_FOLDER
    for folder in (images, labels):
        if not folder.is_dir():
            raise DatasetError(f"{folder}: not found; pass the KITTI object 'training' folder, which holds "
                               f"{IMAGE_FOLDER}/ and {LABEL_FOLDER}/")
    return images, labels
