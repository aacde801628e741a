"""kitti_to_bag: converts a KITTI odometry sequence folder into a rosbag2 (MCAP or sqlite3, kitti2bag topics).

Stamps (header and bag time) are times.txt seconds plus --epoch-offset (default KITTI_EPOCH_S, October 2011:
KITTI odometry times start at 0, which Foxglove shows as 1970 and tf2 reads as "the latest"). The ground truth is
nav_msgs/Odometry world -> kitti_gt in REP-103 axes, like vo_node's odom -> base_link. The bag is written next
to OUT under a temporary name and renamed when complete.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from yolopoint_ros.cli import report_error
from yolopoint_ros.data.atomic import atomic_path
from yolopoint_ros.data.bag import (
    COMPRESSED_FORMATS,
    GROUND_TRUTH_TOPIC,
    KITTI_CAMERA_FRAMES,
    STORAGES,
    BagWriter,
    camera_info_msg,
    camera_info_topic,
    compressed_image_msg,
    image_msg,
    image_topic,
    odometry_msg,
)
from yolopoint_ros.data.kitti import IMAGE_FOLDERS, KITTI_EPOCH_S, KittiSequence
from yolopoint_ros.data.poses import read_poses
from yolopoint_ros.errors import BagError, ConfigError, DatasetError
from yolopoint_ros.progress import ProgressBar

CAMERA_SETS = {"gray": (0, 1), "color": (2, 3), "both": (0, 1, 2, 3)}


def parse_frames(text: str) -> slice:
    """'A:B' (or 'A:', ':B', 'A:B:STEP') -> slice over the sequence's frames, as in Python."""
    parts = text.split(":")
    if len(parts) not in (2, 3):
        raise argparse.ArgumentTypeError(f"--frames {text!r}: expected A:B (e.g. 0:100) or A:B:STEP")
    try:
        start, stop, *step = (int(p) if p.strip() else None for p in parts)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--frames {text!r}: A, B and STEP must be integers") from exc
    if step and step[0] is not None and step[0] <= 0:
        raise argparse.ArgumentTypeError(f"--frames {text!r}: STEP must be positive")
    return slice(start, stop, step[0] if step else None)


def selected_cameras(sequence: KittiSequence, which: str) -> list[int]:
    """Camera indices to write; DatasetError naming the missing folder or calib line."""
    cameras = []
    for cam in CAMERA_SETS[which]:
        folder = sequence.path / IMAGE_FOLDERS[cam]
        key = f"P{cam}"
        if not folder.is_dir():
            # a mono sequence is fine in gray mode; a colour request needs at least image_2
            if cam in (1, 3):
                continue
            raise DatasetError(f"{folder}: folder missing; --cameras {which} needs {IMAGE_FOLDERS[cam]}/")
        if key not in sequence.calib:
            raise DatasetError(f"{sequence.path / 'calib.txt'}: no '{key}:' line for {IMAGE_FOLDERS[cam]}/")
        cameras.append(cam)
    return cameras


def ground_truth(sequence: KittiSequence, poses_path: Path | None) -> np.ndarray | None:
    """N×4×4 T_world_cam of the selected frames, from --poses or the sequence's poses/XX.txt."""
    if poses_path is None:
        return sequence.poses
    poses = read_poses(poses_path)
    numbers = [sequence.frame_number(i) for i in range(len(sequence))]
    if len(poses) <= max(numbers):
        raise DatasetError(
            f"{poses_path}: {len(poses)} poses, but frame {max(numbers)} is selected; it needs one per image"
        )
    return poses[numbers]


def convert(
    sequence: KittiSequence,
    out: Path,
    cameras: list[int],
    poses: np.ndarray | None,
    storage: str,
    epoch_offset_s: float,
    force: bool,
    compressed: str | None = None,
) -> dict[str, int]:
    """Write the bag atomically; returns messages written per topic."""
    progress = ProgressBar(len(sequence), f"kitti_to_bag {sequence.name}", "frames")
    with atomic_path(out, clean_stale=True) as tmp:
        with BagWriter(tmp, storage) as writer:
            for i in range(len(sequence)):
                stamp_ns = round(float(sequence.times[i]) * 1e9) + round(epoch_offset_s * 1e9)  # exact in ns
                for cam in cameras:
                    frame_id = KITTI_CAMERA_FRAMES[cam]
                    image = sequence.image(i, cam)
                    height, width = image.shape[:2]
                    if compressed:  # image_transport's name for the compressed stream of the image topic
                        writer.write(f"{image_topic(cam)}/compressed", stamp_ns,
                                     compressed_image_msg(image, stamp_ns, frame_id, compressed))
                    else:
                        writer.write(image_topic(cam), stamp_ns, image_msg(image, stamp_ns, frame_id))
                    info = camera_info_msg(sequence.calib[f"P{cam}"], width, height, stamp_ns, frame_id)
                    writer.write(camera_info_topic(cam), stamp_ns, info)
                if poses is not None:
                    writer.write(GROUND_TRUTH_TOPIC, stamp_ns, odometry_msg(poses[i], stamp_ns))
                progress.update(i + 1)
        # The new bag is complete here; only now does the old one go (a rename cannot replace a full folder).
        if force and (out.exists() or out.is_symlink()):
            _remove(out)
    return dict(writer.counts)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="kitti_to_bag",
        description="Convert a KITTI odometry sequence (sequences/XX) into a rosbag2 with kitti2bag topics.",
    )
    parser.add_argument("seq_dir", type=Path, help="KITTI sequence folder, e.g. dataset/sequences/00")
    parser.add_argument("out", type=Path, help="bag folder to create")
    parser.add_argument(
        "--poses", type=Path, help="KITTI poses file (default: <root>/poses/XX.txt when it exists)"
    )
    parser.add_argument(
        "--cameras", choices=sorted(CAMERA_SETS), default="gray", help="cameras (default: gray)"
    )
    parser.add_argument("--storage", choices=STORAGES, default="mcap", help="rosbag2 storage (default: mcap)")
    parser.add_argument(
        "--frames", type=parse_frames, metavar="A:B", help="only frames A..B-1 (Python slice)"
    )
    parser.add_argument(
        "--epoch-offset", type=float, default=KITTI_EPOCH_S, metavar="S",
        help=f"seconds added to every times.txt stamp (default {KITTI_EPOCH_S:.0f}: 2011-10-03; 0 keeps times.txt)"
    )
    parser.add_argument("--compressed", choices=COMPRESSED_FORMATS,
                        help="images as sensor_msgs/CompressedImage on <image topic>/compressed (jpeg or png), as "
                             "image_transport records them")
    parser.add_argument("--force", action="store_true", help="replace OUT if it exists")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out: Path = args.out
    if (out.exists() or out.is_symlink()) and not args.force:
        return report_error("kitti_to_bag", ConfigError(f"{out} exists; pass --force to replace it, or choose "
                                                        "another OUT"), 1)
    if not np.isfinite(args.epoch_offset) or args.epoch_offset < 0:
        return report_error("kitti_to_bag", ConfigError(f"--epoch-offset {args.epoch_offset}: must be finite "
                                                        "and >= 0"))
    try:
        sequence = KittiSequence(args.seq_dir, frames=args.frames)
        if out.resolve().is_relative_to(sequence.path.resolve()):
            raise DatasetError(
                f"{out}: is inside the sequence folder {sequence.path}; write the bag elsewhere"
            )
        cameras = selected_cameras(sequence, args.cameras)
        poses = ground_truth(sequence, args.poses)
        started = time.monotonic()
        counts = convert(sequence, out, cameras, poses, args.storage, args.epoch_offset, args.force,
                         args.compressed)
    except (DatasetError, BagError, OSError) as exc:
        return report_error("kitti_to_bag", exc, 1)
    except KeyboardInterrupt:
        print(f"\nkitti_to_bag: interrupted; {out} was not written", file=sys.stderr)
        return 130
    size_mb = sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) / 2**20
    print(
        f"kitti_to_bag: wrote {out} ({args.storage}, {len(sequence)} frames, {size_mb:.1f} MiB, "
        f"{time.monotonic() - started:.1f} s)"
    )
    if poses is None:
        print("kitti_to_bag: no ground truth (no poses file); pass --poses to add it")
    for topic, count in counts.items():
        print(f"  {topic}: {count}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
