"""kitti_synth: render a synthetic KITTI-format stereo sequence (images, calib, times, poses, object labels,
and on request exact depth)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from yolopoint_ros.cli import report_error
from yolopoint_ros.data.atomic import removed_on_failure
from yolopoint_ros.data.poses import read_poses
from yolopoint_ros.data.synth.scenarios import SCENARIOS
from yolopoint_ros.data.synth.world import KITTI_SIZE, build_world, write_world
from yolopoint_ros.errors import YolopointError


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"size {text!r} must look like 1241x376") from exc
    return width, height


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="kitti_synth", description=__doc__)
    parser.add_argument("out_dir", help="dataset root: writes sequences/XX/... and poses/XX.txt under it")
    parser.add_argument("--sequence", default="00", help="sequence name (default 00)")
    parser.add_argument("--frames", type=int, default=None,
                        help="number of frames at 10 Hz (default 150, or every pose of --trajectory)")
    parser.add_argument("--seed", type=int, default=0, help="world seed: same seed, same bytes")
    parser.add_argument("--scenario", choices=SCENARIOS, default="urban")
    parser.add_argument("--trajectory", default=None, help="KITTI poses file for the camera to follow")
    parser.add_argument("--size", type=_size, default=KITTI_SIZE, help="image size WxH (default 1241x376)")
    parser.add_argument("--depth", action="store_true",
                        help="also write the exact depth of cameras 0 and 1 (depth_0/, depth_1/: uint16 PNG, "
                             "metres x 256, 0 = sky), for `yolopoint_train joint --stereo/--temporal`")
    args = parser.parse_args(argv)
    try:
        trajectory = read_poses(args.trajectory) if args.trajectory else None
        frames = args.frames if args.frames is not None else (len(trajectory) if trajectory is not None else 150)
        start = time.perf_counter()
        world = build_world(args.scenario, args.seed, frames, args.size, trajectory)
        root = Path(args.out_dir)
        with removed_on_failure(root / "sequences" / args.sequence, root / "poses" / f"{args.sequence}.txt"):
            seq_dir = write_world(world, root, args.sequence, with_depth=args.depth)
    except (YolopointError, OSError) as exc:
        return report_error("kitti_synth", exc)
    print(f"kitti_synth: {frames} frames ({args.scenario}, seed {args.seed}, {world.trajectory_length_m():.1f} m) "
          f"-> {seq_dir} in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
