"""Seconds per synthetic stereo frame at 1241×376, per scenario: rendering (4 images + labels) and PNG
writing timed per frame (median), plus kitti_synth's end-to-end rate (writes overlap the next render).
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from yolopoint_ros.data.kitti import KittiWriter
from yolopoint_ros.data.synth.scenarios import SCENARIOS
from yolopoint_ros.data.synth.world import KITTI_SIZE, build_world, write_world


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=150, help="sequence length the world is built for")
    parser.add_argument("--samples", type=int, default=20, help="frames timed, spread over the sequence")
    parser.add_argument("--end-to-end", type=int, default=20, help="frames of the end-to-end kitti_synth run")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    print(f"kitti_synth at {KITTI_SIZE[0]}x{KITTI_SIZE[1]}: median over {args.samples} frames of a "
          f"{args.frames}-frame world; wall and CPU (process) seconds")
    with tempfile.TemporaryDirectory() as out:
        for scenario in SCENARIOS:
            start = time.perf_counter()
            world = build_world(scenario, args.seed, args.frames)
            build_s = time.perf_counter() - start
            writer = KittiWriter(out, scenario)
            wall, cpu, write = [], [], []
            for k in np.linspace(0, args.frames - 1, args.samples).astype(int):
                t0, c0 = time.perf_counter(), time.process_time()
                frame = world.frame(int(k))
                t1, c1 = time.perf_counter(), time.process_time()
                for cam, image in enumerate(frame.images):
                    writer.write_image(int(k), cam, image)
                writer.write_labels(int(k), frame.labels)
                wall.append(t1 - t0)
                cpu.append(c1 - c0)
                write.append(time.perf_counter() - t1)
            short = build_world(scenario, args.seed, args.end_to_end)
            t0 = time.perf_counter()
            write_world(short, f"{out}/e2e", scenario)
            end_to_end = (time.perf_counter() - t0) / args.end_to_end
            print(f"{scenario:10s} render {np.median(wall):.3f} s/stereo frame (CPU {np.median(cpu):.3f} s), "
                  f"PNG write {np.median(write):.3f} s, kitti_synth end-to-end {end_to_end:.3f} s/frame; "
                  f"build {build_s:.2f} s, {len(world.scene.static.vertices)} static quads, "
                  f"{len(world.scene.actors)} actors")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
