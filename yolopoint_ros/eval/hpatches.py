"""HPatches-protocol metrics of a Frontend (SuperPoint, DeTone et al. 2018): repeatability, homography
estimation, NN mAP and matching score, over an HPatches sequences folder, and the paper's tables.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from yolopoint_ros.data.image_file import read_image_file
from yolopoint_ros.data.text import finite_numbers, numbered_lines
from yolopoint_ros.errors import DatasetError
from yolopoint_ros.features.base import Features, Frontend
from yolopoint_ros.geometry import warp_points

IMAGES_PER_SEQUENCE = 6
SPLITS = {"i": "illumination", "v": "viewpoint"}


@dataclass(frozen=True)
class Protocol:
    """Image size (rows, cols) the pair is resized to, keypoint budget, NMS radius (px), correctness radius (px)."""

    name: str
    shape_hw: tuple[int, int]
    max_keypoints: int
    nms_radius: int
    epsilon_px: float = 3.0
    # Heatmap threshold of learned detectors (SuperPoint's and YOLOPoint's hpatches.yaml): low, so the
    # budget, not the threshold, decides how many points compete.
    detection_threshold: float = 0.015


REPEATABILITY = Protocol("repeatability", (256, 320), 300, 8)
MATCHING = Protocol("matching", (320, 480), 1000, 8)
HOMOGRAPHY_EPSILONS_PX = (1.0, 3.0, 5.0)


@dataclass(frozen=True)
class HPatchesSequence:
    """Image 1..6 (BGR uint8) of one sequence and H_1_k (3×3, image 1 pixels -> image k pixels), k = 2..6."""

    name: str
    images: tuple[np.ndarray, ...]
    homographies: tuple[np.ndarray, ...]

    @property
    def split(self) -> str:
        return SPLITS[self.name[0]]


def list_sequences(root: str | os.PathLike, max_sequences: int | None = None) -> list[Path]:
    """The i_* and v_* folders of an HPatches sequences folder, sorted by name; with max_sequences, the first
    ones of each split taken in turn (i, v, i, ...), so that a short run still covers both splits."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"HPatches folder {root} does not exist: pass the hpatches-sequences-release folder")
    folders = sorted(p for p in root.iterdir() if p.is_dir() and p.name[:2] in ("i_", "v_"))
    if not folders:
        raise DatasetError(f"{root} holds no i_* or v_* sequence folders: pass the hpatches-sequences-release "
                           "folder or make one with hpatches_eval --make-synthetic")
    if not max_sequences:
        return folders
    by_split = [[f for f in folders if f.name.startswith(prefix)] for prefix in ("i_", "v_")]
    taken = [f for pair in itertools.zip_longest(*by_split) for f in pair if f is not None]
    return sorted(taken[:max_sequences])


HOMOGRAPHY_FORMAT = "an invertible 3×3 homography: 3 lines of 3 numbers"


def load_sequence(folder: str | os.PathLike) -> HPatchesSequence:
    """Read {1..6}.ppm and H_1_2 .. H_1_6 of one sequence folder."""
    folder = Path(folder)
    images = []
    for k in range(1, IMAGES_PER_SEQUENCE + 1):
        image = read_image_file(folder / f"{k}.ppm", cv2.IMREAD_COLOR)
        if image is None:
            raise DatasetError(f"{folder / f'{k}.ppm'} is missing or unreadable: a sequence needs 1.ppm .. 6.ppm")
        images.append(image)
    homographies = []
    for k in range(2, IMAGES_PER_SEQUENCE + 1):
        path = folder / f"H_1_{k}"
        rows = [finite_numbers(line.split(), f"{path}:{line_no}", 3, "a row of the 3×3 homography")
                for line_no, line in numbered_lines(path, HOMOGRAPHY_FORMAT)]
        H = np.array(rows, dtype=np.float64)
        if H.shape != (3, 3) or abs(np.linalg.det(H)) < 1e-12:
            raise DatasetError(f"{path}: {len(rows)} rows, or not invertible; expected {HOMOGRAPHY_FORMAT}")
        homographies.append(H)
    return HPatchesSequence(folder.name, tuple(images), tuple(homographies))


def resize_pair(image_a: np.ndarray, image_b: np.ndarray, H_b_a: np.ndarray, shape_hw: tuple[int, int],
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Both images resized to shape_hw (as pytorch-superpoint's HPatches loader: no crop, each axis scaled)
    and H_b_a (pixels of a -> pixels of b) re-expressed between the resized images."""
    height, width = shape_hw

    def scaling(image: np.ndarray) -> np.ndarray:
        return np.diag([width / image.shape[1], height / image.shape[0], 1.0])

    H = scaling(image_b) @ H_b_a @ np.linalg.inv(scaling(image_a))
    resize = [cv2.resize(im, (width, height), interpolation=cv2.INTER_AREA) for im in (image_a, image_b)]
    return resize[0], resize[1], H / H[2, 2]


def inside(points_px: np.ndarray, shape_hw: tuple[int, int]) -> np.ndarray:
    """Boolean mask of the (u, v) points that lie in an image of shape_hw."""
    height, width = shape_hw
    return (points_px[:, 0] >= 0) & (points_px[:, 0] < width) & (points_px[:, 1] >= 0) & (points_px[:, 1] < height)


def top_k(scores: np.ndarray, k: int) -> np.ndarray:
    """Indices of the k best scores, best first (stable for ties)."""
    return np.argsort(-scores, kind="stable")[:k]


def shared_view(features: Features, H: np.ndarray, other_shape_hw: tuple[int, int], k: int) -> Features:
    """The best k keypoints among those that H maps into the other image (SuperPoint's keep_shared_points)."""
    visible = np.flatnonzero(inside(warp_points(features.keypoints_px, H), other_shape_hw))
    return features.subset(visible[top_k(features.scores[visible], k)])


def repeatability(features_a: Features, features_b: Features, H_b_a: np.ndarray, shape_hw: tuple[int, int],
                  max_keypoints: int = 300, epsilon_px: float = 3.0) -> float | None:
    """SuperPoint's repeatability of one pair: the best max_keypoints points of each image seen by the other,
    (points of a with a point of b within epsilon + the reverse) / (their numbers). None when both are empty."""
    a = shared_view(features_a, H_b_a, shape_hw, max_keypoints)
    b = shared_view(features_b, np.linalg.inv(H_b_a), shape_hw, max_keypoints)
    if len(a) + len(b) == 0:
        return None
    if len(a) == 0 or len(b) == 0:
        return 0.0
    distances = np.linalg.norm(warp_points(a.keypoints_px, H_b_a)[:, None] - b.keypoints_px[None], axis=2)
    repeated = np.sum(distances.min(axis=1) <= epsilon_px) + np.sum(distances.min(axis=0) <= epsilon_px)
    return float(repeated / (len(a) + len(b)))


def descriptor_distances(features_a: Features, features_b: Features) -> np.ndarray:
    """Na×Nb distances: L2 between float descriptors, Hamming between packed binary ones."""
    if features_a.binary != features_b.binary:
        raise ValueError("descriptor_distances: one binary and one float descriptor set cannot be compared")
    if features_a.binary:
        bits_a = np.unpackbits(features_a.descriptors, axis=1).astype(np.float32)
        bits_b = np.unpackbits(features_b.descriptors, axis=1).astype(np.float32)
        # Hamming = |a| + |b| - 2 a·b on {0, 1} bits.
        return bits_a.sum(1)[:, None] + bits_b.sum(1)[None] - 2.0 * bits_a @ bits_b.T
    a = features_a.descriptors.astype(np.float32)
    b = features_b.descriptors.astype(np.float32)
    squared = (a * a).sum(1)[:, None] + (b * b).sum(1)[None] - 2.0 * a @ b.T
    return np.sqrt(np.maximum(squared, 0.0))


def mutual_nearest_neighbours(distances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i in a, j in b) that are each other's nearest descriptor."""
    if distances.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    nn_ab = distances.argmin(axis=1)
    nn_ba = distances.argmin(axis=0)
    i = np.flatnonzero(nn_ba[nn_ab] == np.arange(len(nn_ab)))
    return i, nn_ab[i]


def corner_error_px(H_estimated: np.ndarray, H_true: np.ndarray, shape_hw: tuple[int, int]) -> float:
    """Mean distance (px) between the 4 image corners mapped by the estimated and by the true homography."""
    height, width = shape_hw
    corners = np.array([[0, 0], [0, height - 1], [width - 1, 0], [width - 1, height - 1]], np.float64)
    return float(np.linalg.norm(warp_points(corners, H_estimated) - warp_points(corners, H_true), axis=1).mean())


def homography_corner_error(features_a: Features, features_b: Features, H_b_a: np.ndarray,
                            shape_hw: tuple[int, int]) -> float:
    """Corner error (px) of the H that cv2.findHomography (RANSAC, 3 px) fits to mutual-NN matches; inf when
    there are fewer than 4 matches or RANSAC finds none."""
    i, j = mutual_nearest_neighbours(descriptor_distances(features_a, features_b))
    if len(i) < 4:
        return float("inf")
    H, _ = cv2.findHomography(features_a.keypoints_px[i].astype(np.float64),
                              features_b.keypoints_px[j].astype(np.float64), cv2.RANSAC, 3.0)
    if H is None:
        return float("inf")
    return corner_error_px(H, H_b_a, shape_hw)


def _nn_correctness(features_a: Features, features_b: Features, H_b_a: np.ndarray, distances: np.ndarray,
                    epsilon_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For every point of a: descriptor distance to its nearest neighbour in b, whether that neighbour lies
    within epsilon of its true position, and whether any point of b does (a true correspondence exists)."""
    warped = warp_points(features_a.keypoints_px, H_b_a)
    spatial = np.linalg.norm(warped[:, None] - features_b.keypoints_px[None], axis=2)
    nn = distances.argmin(axis=1)
    rows = np.arange(len(nn))
    return distances[rows, nn], spatial[rows, nn] <= epsilon_px, spatial.min(axis=1) <= epsilon_px


def nn_average_precision(features_a: Features, features_b: Features, H_b_a: np.ndarray,
                         epsilon_px: float = 3.0) -> float | None:
    """Area under the precision-recall curve of nearest-neighbour matching (SuperPoint's NN mAP, one pair,
    one direction): a's NN matches ranked by descriptor distance, correct when within epsilon of the true
    position, recall counted against the points of a that have a true correspondence. None without any."""
    if len(features_a) == 0 or len(features_b) == 0:
        return None
    nn_distance, correct, has_correspondence = _nn_correctness(
        features_a, features_b, H_b_a, descriptor_distances(features_a, features_b), epsilon_px)
    positives = int(has_correspondence.sum())
    if positives == 0:
        return None
    ranked = correct[np.argsort(nn_distance, kind="stable")]
    precision_at_hit = np.cumsum(ranked)[ranked] / (np.flatnonzero(ranked) + 1)
    return float(precision_at_hit.sum() / positives)


def matching_score(features_a: Features, features_b: Features, H_b_a: np.ndarray,
                   epsilon_px: float = 3.0) -> float | None:
    """Correct nearest-neighbour matches over the keypoints in the shared view, averaged over both
    directions (SuperPoint's compute_matching_score). Features are expected restricted to the shared view."""
    if len(features_a) == 0 or len(features_b) == 0:
        return None
    distances = descriptor_distances(features_a, features_b)
    _, correct_ab, _ = _nn_correctness(features_a, features_b, H_b_a, distances, epsilon_px)
    _, correct_ba, _ = _nn_correctness(features_b, features_a, np.linalg.inv(H_b_a), distances.T, epsilon_px)
    return float((correct_ab.mean() + correct_ba.mean()) / 2)


@dataclass
class PairScores:
    """Per-pair numbers of one frontend, grouped by split ('illumination' | 'viewpoint')."""

    repeatability: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in SPLITS.values()})
    corner_error_px: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in SPLITS.values()})
    nn_map: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in SPLITS.values()})
    matching_score: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in SPLITS.values()})


@dataclass(frozen=True)
class HPatchesResult:
    """One frontend's HPatches numbers: means over image pairs (1, k); None where a split has no pair."""

    frontend: str
    repeatability: dict[str, float | None]  # split -> fraction
    homography_correctness: dict[str, dict[str, float | None]]  # 'all' | split -> {epsilon px: fraction}
    nn_map: dict[str, float | None]  # 'all' | split -> average precision
    matching_score: dict[str, float | None]  # 'all' | split -> fraction
    pairs: dict[str, int]  # split -> image pairs evaluated

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def summarise(frontend: str, scores: PairScores) -> HPatchesResult:
    """Means over pairs of per-pair scores, per split and over all pairs."""
    def by_split(values: dict[str, list[float]]) -> dict[str, float | None]:
        means = {split: _mean(v) for split, v in values.items()}
        means["all"] = _mean([x for v in values.values() for x in v])
        return means

    def correctness(errors: list[float]) -> dict[str, float | None]:
        return {f"{eps:g}": _mean([float(e <= eps) for e in errors]) for eps in HOMOGRAPHY_EPSILONS_PX}

    errors = scores.corner_error_px
    return HPatchesResult(
        frontend=frontend,
        repeatability={split: _mean(v) for split, v in scores.repeatability.items()},
        homography_correctness={"all": correctness([e for v in errors.values() for e in v]),
                                **{split: correctness(v) for split, v in errors.items()}},
        nn_map=by_split(scores.nn_map),
        matching_score=by_split(scores.matching_score),
        pairs={split: len(v) for split, v in errors.items()},
    )


def score_sequence(sequence: HPatchesSequence, repeatability_frontend: Frontend, matching_frontend: Frontend,
                   scores: PairScores, repeatability_protocol: Protocol = REPEATABILITY,
                   matching_protocol: Protocol = MATCHING) -> None:
    """Add the five pairs (1, k) of one sequence to `scores`."""
    split = sequence.split
    rep, mat = repeatability_protocol, matching_protocol
    for image_k, H_k_1 in zip(sequence.images[1:], sequence.homographies, strict=True):
        a, b, H = resize_pair(sequence.images[0], image_k, H_k_1, rep.shape_hw)
        value = repeatability(*repeatability_frontend.detect([a, b]), H, rep.shape_hw, rep.max_keypoints,
                              rep.epsilon_px)
        if value is not None:
            scores.repeatability[split].append(value)

        a, b, H = resize_pair(sequence.images[0], image_k, H_k_1, mat.shape_hw)
        features_a, features_b = matching_frontend.detect([a, b])
        features_a = shared_view(features_a, H, mat.shape_hw, mat.max_keypoints)
        features_b = shared_view(features_b, np.linalg.inv(H), mat.shape_hw, mat.max_keypoints)
        scores.corner_error_px[split].append(homography_corner_error(features_a, features_b, H, mat.shape_hw))
        for target, metric in ((scores.nn_map, nn_average_precision), (scores.matching_score, matching_score)):
            value = metric(features_a, features_b, H, mat.epsilon_px)
            if value is not None:
                target[split].append(value)


def evaluate_frontend(sequence_folders: Sequence[str | os.PathLike], frontend_for: Callable[[Protocol], Frontend],
                      name: str | None = None, repeatability_protocol: Protocol = REPEATABILITY,
                      matching_protocol: Protocol = MATCHING) -> HPatchesResult:
    """All protocols on the given sequence folders; frontend_for(protocol) gives the frontend set up for it."""
    repeatability_frontend = frontend_for(repeatability_protocol)
    matching_frontend = frontend_for(matching_protocol)
    scores = PairScores()
    for folder in sequence_folders:
        score_sequence(load_sequence(folder), repeatability_frontend, matching_frontend, scores,
                       repeatability_protocol, matching_protocol)
    return summarise(name or matching_frontend.name, scores)


def with_protocol_settings(frontend: Frontend, protocol: Protocol) -> Frontend:
    """A copy of a frontend whose `config` (a dataclass with `merged`, as YoloPointConfig) takes the protocol's
    keypoint budget, NMS radius and detection threshold, for the settings that config has; others as they are."""
    config = getattr(frontend, "config", None)
    if config is None or not dataclasses.is_dataclass(config) or not hasattr(config, "merged"):
        return frontend
    wanted = {"max_keypoints": protocol.max_keypoints, "nms_radius": protocol.nms_radius,
              "detection_threshold": protocol.detection_threshold}
    known = {f.name for f in dataclasses.fields(config)}
    configured = copy.copy(frontend)  # shares the network; only the post-processing settings differ
    configured.config = config.merged({k: v for k, v in wanted.items() if k in known})
    return configured


def _cell(value: float | None) -> str:
    return "  n/a" if value is None else f"{value:.3f}"


def format_tables(results: Sequence[HPatchesResult], repeatability_protocol: Protocol = REPEATABILITY,
                  matching_protocol: Protocol = MATCHING) -> str:
    """The paper's two HPatches tables (rows = frontends), each headed by its protocol and units."""
    rep, mat = repeatability_protocol, matching_protocol
    width = max([len("frontend")] + [len(r.frontend) for r in results])
    lines = [
        f"Repeatability (fraction of points re-detected within {rep.epsilon_px:g} px; SuperPoint protocol: "
        f"{rep.shape_hw[0]}x{rep.shape_hw[1]}, top {rep.max_keypoints} points, NMS {rep.nms_radius} px)",
        f"{'frontend':<{width}}  illumination  viewpoint  pairs(i/v)",
    ]
    for r in results:
        lines.append(f"{r.frontend:<{width}}  {_cell(r.repeatability['illumination']):>12}  "
                     f"{_cell(r.repeatability['viewpoint']):>9}  {r.pairs['illumination']}/{r.pairs['viewpoint']}")
    eps_columns = "  ".join(f"H eps={eps:g}" for eps in HOMOGRAPHY_EPSILONS_PX)
    lines += [
        "",
        f"Homography estimation, NN mAP, matching score (all pairs; SuperPoint protocol: "
        f"{mat.shape_hw[0]}x{mat.shape_hw[1]}, top {mat.max_keypoints} points, NMS {mat.nms_radius} px)",
        f"{'frontend':<{width}}  {eps_columns}  NN mAP  M. score",
    ]
    for r in results:
        correctness = r.homography_correctness["all"]
        cells = "  ".join(f"{_cell(correctness[f'{eps:g}']):>7}" for eps in HOMOGRAPHY_EPSILONS_PX)
        lines.append(f"{r.frontend:<{width}}  {cells}  {_cell(r.nn_map['all']):>6}  "
                     f"{_cell(r.matching_score['all']):>8}")
    lines += [
        "  H eps=k: fraction of pairs whose mean corner error is <= k px (mutual NN matches, RANSAC homography);",
        f"  NN mAP: average precision of nearest-neighbour matches ranked by descriptor distance; M. score: "
        f"fraction of shared-view points whose nearest neighbour is correct (both: within {mat.epsilon_px:g} px).",
        f"  NMS and detection threshold {mat.detection_threshold:g} reach frontends with a config (YOLOPoint); "
        "ORB and SIFT get the point budget as num_features.",
    ]
    return "\n".join(lines)
