"""Image files through OpenCV's codecs, with Python's file I/O around them: a failed write (full disk, file-size
limit) raises OSError instead of leaving a silently cut file, and a corrupt file is None without OpenCV's log."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np


def read_image_file(path: str | os.PathLike, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray | None:
    """The decoded image, or None when the file is missing, unreadable or not an image (the caller says why)."""
    try:
        data = np.frombuffer(Path(path).read_bytes(), np.uint8)
    except OSError:
        return None
    if data.size == 0:
        return None
    previous = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # the caller's error names the file
    try:
        return cv2.imdecode(data, flags)
    finally:
        cv2.utils.logging.setLogLevel(previous)


def write_image_file(path: str | os.PathLike, image: np.ndarray, params: Sequence[int] = ()) -> None:
    """Encode `image` in the format of the path's suffix and write it; OSError (with the path) when it fails."""
    path = Path(path)
    ok, data = cv2.imencode(path.suffix, image, list(params))
    if not ok:
        raise ValueError(f"{path}: OpenCV cannot encode a {image.dtype} {image.shape} image as {path.suffix}")
    path.write_bytes(data.tobytes())
