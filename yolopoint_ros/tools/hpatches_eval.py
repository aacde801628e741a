"""`hpatches_eval`: the HPatches tables of the YOLOPoint paper (repeatability, homography estimation, NN mAP,
matching score) for one or more frontends; `--make-synthetic` writes an HPatches-format folder to try it on.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable

from yolopoint_ros.cli import report_error
from yolopoint_ros.errors import YolopointError
from yolopoint_ros.eval.hpatches import (
    MATCHING,
    REPEATABILITY,
    Protocol,
    evaluate_frontend,
    format_tables,
    list_sequences,
    with_protocol_settings,
)
from yolopoint_ros.eval.hpatches_synth import make_hpatches_like
from yolopoint_ros.features.base import Frontend
from yolopoint_ros.features.factory import FRONTENDS, make_frontend


def protocol_frontends(name: str, weights: str | None, device: str) -> Callable[[Protocol], Frontend]:
    """frontend_for(protocol): ORB/SIFT built with num_features = the budget; a network loaded once and
    re-configured per protocol through its config (max_keypoints, nms_radius, detection_threshold)."""
    if name in ("orb", "sift"):
        return lambda protocol: make_frontend(name, num_features=protocol.max_keypoints)
    loaded = make_frontend(name, weights=weights, device=device)
    return lambda protocol: with_protocol_settings(loaded, protocol)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hpatches_eval", description=__doc__)
    parser.add_argument("folder", nargs="?", help="HPatches sequences folder: {i_*,v_*}/{1..6}.ppm and H_1_k")
    parser.add_argument("--frontend", action="append", choices=FRONTENDS,
                        help="frontend to evaluate, repeat for more rows (default: yolopoint, orb and sift)")
    parser.add_argument("--weights", help="YOLOPoint checkpoint (default: the bundled one)")
    parser.add_argument("--device", default="auto", help="torch device for yolopoint: auto, cpu, cuda")
    parser.add_argument("--max-sequences", type=int, help="evaluate only N sequences: the first of each split in turn")
    parser.add_argument("--json", action="store_true", help="print the results as JSON instead of tables")
    parser.add_argument("--make-synthetic", metavar="OUT", help="write an HPatches-format folder to OUT and exit")
    parser.add_argument("--sequences", type=int, default=20, help="with --make-synthetic: number of sequences")
    parser.add_argument("--seed", type=int, default=0, help="with --make-synthetic: random seed")
    parser.add_argument("--image-size", type=int, nargs=2, default=(480, 640), metavar=("ROWS", "COLS"),
                        help="with --make-synthetic: size of the written images")
    parser.add_argument("--source-images", nargs="+", metavar="IMAGE",
                        help="with --make-synthetic: cut sequences from these images instead of procedural textures")
    args = parser.parse_args(argv)
    try:
        if args.make_synthetic:
            folders = make_hpatches_like(args.make_synthetic, args.sequences, args.seed, args.source_images,
                                         tuple(args.image_size))
            print(f"hpatches_eval: wrote {len(folders)} sequences to {args.make_synthetic}")
            return 0
        if not args.folder:
            parser.error("give the HPatches folder, or --make-synthetic OUT")
        frontends = args.frontend or ["yolopoint", "orb", "sift"]
        folders = list_sequences(args.folder, args.max_sequences)
        results = [evaluate_frontend(folders, protocol_frontends(name, args.weights, args.device), name)
                   for name in frontends]
    except (YolopointError, OSError) as exc:
        return report_error("hpatches_eval", exc)
    if args.json:
        protocols = {p.name: {"shape_hw": list(p.shape_hw), "max_keypoints": p.max_keypoints,
                              "nms_radius": p.nms_radius, "epsilon_px": p.epsilon_px}
                     for p in (REPEATABILITY, MATCHING)}
        print(json.dumps({"folder": args.folder, "sequences": len(folders), "protocols": protocols,
                          "results": [r.to_json() for r in results]}, indent=2))
    else:
        print(f"HPatches: {len(folders)} sequences in {args.folder}")
        print(format_tables(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
