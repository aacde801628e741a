"""`view_pair_eval`: how well a frontend matches true 3D views, with ground truth from depth: the left and right
images of a frame (stereo) and the left images of frames k and k + gap (temporal) of `kitti_synth --depth`
sequences. Matches are the VO's (mutual nearest neighbours under its distance limit, over the whole image); one
is correct when the first keypoint, carried over by depth and pose, lands within --epsilon px of the second.

  view_pair_eval SYNTH/sequences/00 SYNTH/sequences/01 [--frontend yolopoint --frontend orb] [--weights W]
                 [--yolopoint NAME=VALUE]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass

import numpy as np

from yolopoint_ros.cli import report_error
from yolopoint_ros.data.kitti import KittiSequence
from yolopoint_ros.errors import ConfigError, YolopointError
from yolopoint_ros.features.base import Frontend
from yolopoint_ros.features.factory import FRONTENDS, make_frontend
from yolopoint_ros.features.yolopoint_config import parse_settings
from yolopoint_ros.train.correspondence import VIEW_KINDS, Views, check_views, sequence_views
from yolopoint_ros.vo.config import VOConfig
from yolopoint_ros.vo.matching import match_features


@dataclass(frozen=True)
class PairScore:
    """One pair: matches, those whose first point is seen in the second view (checkable), the correct ones."""

    matches: int
    checkable: int
    correct: int


MATCHING = VOConfig()  # the VO's default descriptor distance limits


def score_views(frontend: Frontend, views: Views, epsilon_px: float = 3.0) -> PairScore:
    """Detect in both views, match as the VO does, and check each match against the depth-and-pose truth."""
    first, second = frontend.detect([views.first, views.second])
    matches = match_features(first, second, MATCHING.max_l2_distance, MATCHING.max_hamming_distance)
    carried, visible = views.carry(first.keypoints_px[matches.index_a])
    error = np.linalg.norm(carried - second.keypoints_px[matches.index_b], axis=1)
    return PairScore(len(matches), int(visible.sum()), int((visible & (error <= epsilon_px)).sum()))


def evaluate(frontend: Frontend, sequences: list[KittiSequence], kind: str, every: int, gap: int,
             epsilon_px: float) -> list[PairScore]:
    scores = []
    for sequence in sequences:
        for i in range(0, len(sequence) - (gap if kind == "temporal" else 0), every):
            scores.append(score_views(frontend, sequence_views(sequence, i, kind, i + gap), epsilon_px))
    return scores


def summary(name: str, kind: str, scores: list[PairScore]) -> dict:
    checkable = sum(s.checkable for s in scores)
    return {"frontend": name, "kind": kind, "pairs": len(scores),
            "precision": sum(s.correct for s in scores) / checkable if checkable else 0.0,
            "median_correct": float(np.median([s.correct for s in scores])),
            "median_matches": float(np.median([s.matches for s in scores])),
            "scores": [asdict(s) for s in scores]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="view_pair_eval", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sequences", nargs="+", help="kitti_synth --depth sequence folders (<root>/sequences/XX)")
    parser.add_argument("--frontend", action="append", choices=FRONTENDS,
                        help="frontend to evaluate, repeat for more rows (default: yolopoint, orb and sift)")
    parser.add_argument("--weights", help="YOLOPoint checkpoint (default: the bundled one)")
    parser.add_argument("--device", default="auto", help="torch device for yolopoint: auto, cpu, cuda")
    parser.add_argument("--yolopoint", action="append", metavar="NAME=VALUE",
                        help="a YOLOPoint frontend setting, as vo_offline's (e.g. backend=onnx_int8); repeat for more")
    parser.add_argument("--every", type=int, default=4, help="first frame of a pair every N frames (4)")
    parser.add_argument("--gap", type=int, default=2, help="frames between the views of a temporal pair (2)")
    parser.add_argument("--epsilon", type=float, default=3.0, help="correct within this many pixels (3)")
    parser.add_argument("--json", action="store_true", help="print the results (and every pair) as JSON")
    args = parser.parse_args(argv)
    try:
        if args.every < 1 or args.gap < 1 or args.epsilon <= 0:
            raise ConfigError("--every and --gap must be at least 1 and --epsilon positive")
        sequences = [KittiSequence(path) for path in args.sequences]
        for sequence in sequences:
            for kind in VIEW_KINDS:
                check_views(sequence, kind)
        results = []
        for name in args.frontend or ["yolopoint", "orb", "sift"]:
            frontend = make_frontend(name, weights=args.weights, device=args.device,
                                     yolopoint_settings=parse_settings(args.yolopoint))
            for kind in VIEW_KINDS:
                results.append(summary(name, kind, evaluate(frontend, sequences, kind, args.every, args.gap,
                                                            args.epsilon)))
    except (YolopointError, OSError) as exc:
        return report_error("view_pair_eval", exc)
    if args.json:
        print(json.dumps({"sequences": args.sequences, "every": args.every, "gap": args.gap,
                          "epsilon_px": args.epsilon, "results": results}, indent=2))
        return 0
    print(f"view_pair_eval: {len(sequences)} sequence(s), a pair every {args.every} frames, temporal gap {args.gap}, "
          f"correct within {args.epsilon:g} px")
    print(f"{'frontend':10s} {'pairs':>8s} {'kind':>9s} {'precision':>10s} {'correct/pair':>13s} {'matches/pair':>13s}")
    for r in results:
        print(f"{r['frontend']:10s} {r['pairs']:8d} {r['kind']:>9s} {r['precision']:10.3f} {r['median_correct']:13.0f} "
              f"{r['median_matches']:13.0f}")
    print("  precision: correct matches / matches whose first point is seen in the second view; per pair: medians")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
