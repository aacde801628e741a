"""KITTI pose files: one 3×4 row-major T_world_cam per line (world = first camera-0 frame)."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import BinaryIO

import numpy as np

from yolopoint_ros.data.atomic import atomic_path
from yolopoint_ros.data.text import finite_numbers, numbered_lines
from yolopoint_ros.errors import DatasetError

POSES_FORMAT = "12 numbers per line: a 3×4 row-major pose"


def read_poses(path: str | os.PathLike) -> np.ndarray:
    """Read a KITTI poses file into N×4×4 T_world_cam; raises DatasetError naming the file and line."""
    path = Path(path)
    rows = [finite_numbers(line.split(), f"{path}:{line_no}", 12, POSES_FORMAT)
            for line_no, line in numbered_lines(path, f"a KITTI poses file ({POSES_FORMAT})")]
    if not rows:
        raise DatasetError(f"{path}: no poses in the file; expected a KITTI poses file ({POSES_FORMAT})")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :4] = np.asarray(rows).reshape(-1, 3, 4)
    return poses


def format_pose(T_world_cam: np.ndarray) -> str:
    """One KITTI pose line (3×4 row-major, 9 significant digits) without the newline."""
    return " ".join(f"{v:.9e}" for v in np.asarray(T_world_cam)[:3, :4].reshape(-1))


def write_poses(path: str | os.PathLike, poses: np.ndarray) -> None:
    """Write N×4×4 poses in KITTI format, atomically (the file is complete or absent)."""
    with atomic_path(path) as tmp:
        tmp.write_text("".join(format_pose(T) + "\n" for T in poses))


def times_path_for(trajectory_path: str | os.PathLike) -> Path:
    """The stamps file written beside a trajectory: traj.txt -> traj_times.txt (KITTI times.txt format)."""
    path = Path(trajectory_path)
    return path.with_name(f"{path.stem}_times{path.suffix or '.txt'}")


# How often TrajectoryWriter makes its lines durable (fsync): ~4 ms per file on this machine's disk, 7 ms per frame
# when it was done for every line, in the node's VO thread and in vo_offline's loop (bench/README.md, issue 14).
SYNC_INTERVAL_S = 1.0


class TrajectoryWriter:
    """Appends one KITTI pose line per frame, and its stamp to times_path_for(path), each line written out at once.

    A killed run keeps every finished frame (each line reaches the operating system when it is written); the
    files are synced to the disk at most every SYNC_INTERVAL_S and on close, so a power cut loses at most that
    last second. The stamps let an evaluation pair poses with ground truth even when frames were dropped. A write
    that fails (full disk) is undone, so the files never end in a cut line.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.times_path = times_path_for(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # Unbuffered: each line reaches the file at once, and a failed one can be cut off again.
        self._file: BinaryIO = open(self.path, "wb", buffering=0)  # noqa: SIM115 (lives as long as the writer)
        self._times: BinaryIO = open(self.times_path, "wb", buffering=0)  # noqa: SIM115
        self._synced_at = time.monotonic()

    def write(self, T_world_cam: np.ndarray, stamp_s: float) -> None:
        if not np.all(np.isfinite(T_world_cam)) or not np.isfinite(stamp_s):
            raise ValueError("refusing to write a non-finite pose or stamp")
        # The stamp goes first: a pose line is only ever present together with its stamp.
        lines = ((self._times, f"{stamp_s:.9f}\n"), (self._file, format_pose(T_world_cam) + "\n"))
        ends = [file.tell() for file, _ in lines]
        for file, line in lines:
            try:
                data = memoryview(line.encode())
                while data:
                    data = data[file.write(data):]
            except OSError as exc:
                for (undone, _), end in zip(lines, ends, strict=True):
                    os.ftruncate(undone.fileno(), end)
                    undone.seek(end)
                raise OSError(exc.errno, exc.strerror, file.name) from exc
        if time.monotonic() - self._synced_at >= SYNC_INTERVAL_S:
            self._sync()

    def _sync(self) -> None:
        for file in (self._times, self._file):
            try:
                os.fsync(file.fileno())
            except OSError as exc:
                raise OSError(exc.errno, exc.strerror, file.name) from exc
        self._synced_at = time.monotonic()

    def close(self) -> None:
        if self._file.closed:
            return
        try:
            self._sync()
        finally:
            self._file.close()
            self._times.close()

    def __enter__(self) -> TrajectoryWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
