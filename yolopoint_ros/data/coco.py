"""COCO 2017 object annotations (`annotations/instances_<split>.json`): the class list and each image's boxes.

Boxes come as M×5 float32 rows (class_id, x_min, y_min, x_max, y_max) in pixels of the image, class_id the
index of the category in the file's category list sorted by id (COCO's 80 classes -> 0..79). Crowd regions
(`iscrowd: 1`) have class_id IGNORED_REGION: neither an object nor background for the detector.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from yolopoint_ros.classes import IGNORED_REGION
from yolopoint_ros.errors import DatasetError


@dataclass(frozen=True)
class CocoImage:
    """One image of the split: its file name inside the image folder, size and boxes (M×5, see the module)."""

    image_id: int
    file_name: str
    width: int
    height: int
    boxes: np.ndarray


@dataclass(frozen=True)
class CocoInstances:
    """A parsed instances file: class names in class_id order and the images, in the file's order."""

    names: tuple[str, ...]
    images: tuple[CocoImage, ...]


def _field(entry: object, key: str, kind: type | tuple[type, ...], where: str) -> object:
    if not isinstance(entry, dict) or key not in entry:
        raise DatasetError(f"{where}: no {key!r}; a COCO instances file has it in every entry")
    value = entry[key]
    if not isinstance(value, kind) or isinstance(value, bool):
        raise DatasetError(f"{where}: {key!r} is {value!r}, not {getattr(kind, '__name__', kind)}")
    return value


def read_instances(path: str | os.PathLike) -> CocoInstances:
    """Parse a COCO instances JSON. A syntax error names the file, line and column; a bad entry names the file
    and the entry (`annotations[12] (id 345)`): COCO's own files are one line long."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: COCO annotation file not found; "
                           "expected <coco>/annotations/instances_<split>.json")
    try:
        data = json.loads(path.read_bytes())
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}:{exc.lineno}:{exc.colno}: not valid JSON ({exc.msg}); "
                           "download the file again") from None
    except UnicodeDecodeError as exc:
        raise DatasetError(f"{path}: not a UTF-8 JSON file ({exc}); download the file again") from exc
    for key in ("images", "annotations", "categories"):
        if not isinstance(data, dict) or not isinstance(data.get(key), list):
            raise DatasetError(f"{path}: no {key!r} list; is this an instances_*.json (not captions or keypoints)?")
    categories = []
    for i, entry in enumerate(data["categories"]):
        where = f"{path}: categories[{i}]"
        categories.append((_field(entry, "id", int, where), _field(entry, "name", str, where)))
    categories.sort()
    class_of = {category_id: index for index, (category_id, _) in enumerate(categories)}
    boxes: dict[int, list[list[float]]] = {}
    images = []
    for i, entry in enumerate(data["images"]):
        where = f"{path}: images[{i}]"
        image_id = _field(entry, "id", int, where)
        images.append((image_id, _field(entry, "file_name", str, where), _field(entry, "width", int, where),
                       _field(entry, "height", int, where)))
        boxes[image_id] = []
    for i, entry in enumerate(data["annotations"]):
        where = f"{path}: annotations[{i}] (id {entry.get('id') if isinstance(entry, dict) else '?'})"
        image_id = _field(entry, "image_id", int, where)
        category_id = _field(entry, "category_id", int, where)
        bbox = _field(entry, "bbox", list, where)
        if image_id not in boxes:
            raise DatasetError(f"{where}: image_id {image_id} is not in 'images'")
        if category_id not in class_of:
            raise DatasetError(f"{where}: category_id {category_id} is not in 'categories'")
        if len(bbox) != 4 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in bbox) \
                or not np.all(np.isfinite(bbox)) or bbox[2] < 0 or bbox[3] < 0:
            raise DatasetError(f"{where}: bbox {bbox} must be [x, y, width, height], finite, sizes >= 0")
        x, y, w, h = (float(v) for v in bbox)
        crowd = entry.get("iscrowd", 0) == 1
        boxes[image_id].append([IGNORED_REGION if crowd else class_of[category_id], x, y, x + w, y + h])
    return CocoInstances(
        tuple(name for _, name in categories),
        tuple(CocoImage(image_id, file_name, width, height, np.array(boxes[image_id], np.float32).reshape(-1, 5))
              for image_id, file_name, width, height in images))
