"""HPatches protocol: the generator's folders, the metrics on known answers, real frontends and the tool."""

from __future__ import annotations

import hashlib
import json

import cv2
import numpy as np
import pytest

from yolopoint_ros.errors import DatasetError
from yolopoint_ros.eval.hpatches import (
    MATCHING,
    REPEATABILITY,
    Protocol,
    corner_error_px,
    descriptor_distances,
    evaluate_frontend,
    list_sequences,
    load_sequence,
    matching_score,
    nn_average_precision,
    repeatability,
    resize_pair,
    with_protocol_settings,
)
from yolopoint_ros.eval.hpatches_synth import make_hpatches_like
from yolopoint_ros.features.base import Features
from yolopoint_ros.features.factory import make_frontend
from yolopoint_ros.geometry import warp_points
from yolopoint_ros.tools.hpatches_eval import main

SMALL_HW = (240, 320)


@pytest.fixture(scope="module")
def hpatches_folder(tmp_path_factory):
    """Four small sequences: i_synth_000, v_synth_001, i_synth_002, v_synth_003."""
    root = tmp_path_factory.mktemp("hp") / "hpatches"
    make_hpatches_like(root, 4, seed=7, image_hw=SMALL_HW)
    return root


def features(keypoints_px, scores=None, descriptors=None, binary=False) -> Features:
    keypoints_px = np.asarray(keypoints_px, np.float32).reshape(-1, 2)
    n = len(keypoints_px)
    scores = np.linspace(1.0, 0.5, n).astype(np.float32) if scores is None else np.asarray(scores, np.float32)
    descriptors = np.eye(max(n, 1), dtype=np.float32)[:n] if descriptors is None else descriptors
    return Features(keypoints_px, scores, descriptors, np.zeros((0, 6), np.float32), binary)


class OracleFrontend:
    """Returns, for each image the evaluation feeds it, the true positions of a fixed grid of scene points
    (grid in image 1, warped by the true homography into image k) with one unique descriptor per point."""

    name = "oracle"
    class_names: tuple[str, ...] = ()

    def __init__(self, folders, protocol: Protocol):
        rng = np.random.default_rng(0)
        height, width = protocol.shape_hw
        v, u = np.mgrid[8:height - 8:16, 8:width - 8:16]
        grid = np.stack((u.ravel(), v.ravel()), 1).astype(np.float64) + rng.uniform(-3, 3, (u.size, 2))
        self._descriptors = rng.normal(size=(len(grid), 32)).astype(np.float32)
        self._descriptors /= np.linalg.norm(self._descriptors, axis=1, keepdims=True)
        self._scores = rng.uniform(0.1, 1.0, len(grid)).astype(np.float32)
        self._by_image: dict[bytes, Features] = {}
        for folder in folders:
            sequence = load_sequence(folder)
            for image_k, H_k_1 in zip(sequence.images[1:], sequence.homographies, strict=True):
                a, b, H = resize_pair(sequence.images[0], image_k, H_k_1, protocol.shape_hw)
                self._by_image[self._key(a)] = self._points(grid, np.eye(3), protocol.shape_hw)
                self._by_image[self._key(b)] = self._points(grid, H, protocol.shape_hw)

    @staticmethod
    def _key(image: np.ndarray) -> bytes:
        return hashlib.sha1(image.tobytes()).digest()

    def _points(self, grid: np.ndarray, H: np.ndarray, shape_hw) -> Features:
        warped = warp_points(grid, H)
        seen = (warped[:, 0] >= 0) & (warped[:, 0] < shape_hw[1]) & (warped[:, 1] >= 0) & (warped[:, 1] < shape_hw[0])
        return features(warped[seen], self._scores[seen], self._descriptors[seen])

    def detect(self, images):
        return [self._by_image[self._key(image)] for image in images]


class RandomFrontend:
    """Uniformly random keypoints and descriptors: what the metrics must score as chance."""

    name = "random"
    class_names: tuple[str, ...] = ()

    def __init__(self, num_points: int):
        self.num_points = num_points
        self._rng = np.random.default_rng(1)

    def detect(self, images):
        out = []
        for image in images:
            height, width = image.shape[:2]
            keypoints = self._rng.uniform((0, 0), (width, height), (self.num_points, 2))
            descriptors = self._rng.normal(size=(self.num_points, 32)).astype(np.float32)
            descriptors /= np.linalg.norm(descriptors, axis=1, keepdims=True)
            out.append(features(keypoints, self._rng.uniform(size=self.num_points), descriptors))
        return out


def test_generator_writes_hpatches_layout_deterministically(tmp_path, hpatches_folder):
    folders = list_sequences(hpatches_folder)
    assert [f.name for f in folders] == ["i_synth_000", "i_synth_002", "v_synth_001", "v_synth_003"]
    for folder in folders:
        assert sorted(p.name for p in folder.iterdir()) == (
            [f"{k}.ppm" for k in range(1, 7)] + [f"H_1_{k}" for k in range(2, 7)])
        assert (folder / "1.ppm").read_bytes()[:2] == b"P6"
    again = tmp_path / "again"
    make_hpatches_like(again, 4, seed=7, image_hw=SMALL_HW)
    other = tmp_path / "other"
    make_hpatches_like(other, 1, seed=8, image_hw=SMALL_HW)
    for name in ("i_synth_000/3.ppm", "v_synth_001/6.ppm", "v_synth_003/H_1_4"):
        assert (again / name).read_bytes() == (hpatches_folder / name).read_bytes()
    assert (other / "i_synth_000/1.ppm").read_bytes() != (hpatches_folder / "i_synth_000/1.ppm").read_bytes()


def test_generated_homographies_describe_the_images(hpatches_folder):
    illumination = load_sequence(hpatches_folder / "i_synth_000")
    assert all(np.array_equal(H, np.eye(3)) for H in illumination.homographies)
    assert not np.array_equal(illumination.images[0], illumination.images[5])
    viewpoint = load_sequence(hpatches_folder / "v_synth_001")
    height, width = SMALL_HW
    for image_k, H in zip(viewpoint.images[1:], viewpoint.homographies, strict=True):
        assert not np.allclose(H, np.eye(3), atol=1e-3)
        # Image 1 warped by H_1_k must reproduce image k where image 1 has content.
        warped = cv2.warpPerspective(viewpoint.images[0], H, (width, height)).astype(np.float32)
        covered = cv2.warpPerspective(np.ones(SMALL_HW, np.uint8), H, (width, height)) > 0
        covered = cv2.erode(covered.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        assert covered.mean() > 0.3
        error = np.abs(warped - image_k.astype(np.float32)).mean(axis=2)[covered]
        assert error.mean() < 2.0  # measured <= 0.01; H shifted by 6 px gives ~17 on this texture


def test_generator_cuts_sequences_from_given_images(tmp_path, hpatches_folder):
    source = load_sequence(hpatches_folder / "v_synth_003").images[0]  # 240×320, any real image would do
    (i_folder, v_folder) = make_hpatches_like(tmp_path / "from_source", 2, seed=1, source_images=[source],
                                              image_hw=(120, 160))
    first = load_sequence(i_folder).images[0].astype(np.float32)
    assert np.abs(first - source[60:180, 80:240]).mean() < 1.0  # image 1 is the centre of the source
    assert load_sequence(v_folder).images[0].shape == (120, 160, 3)


def test_short_runs_cover_both_splits(hpatches_folder):
    assert [f.name for f in list_sequences(hpatches_folder, 2)] == ["i_synth_000", "v_synth_001"]
    assert [f.name for f in list_sequences(hpatches_folder, 3)] == ["i_synth_000", "i_synth_002", "v_synth_001"]


def test_generator_refuses_a_non_empty_folder(tmp_path):
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "file").write_text("x")
    with pytest.raises(DatasetError, match="already exists"):
        make_hpatches_like(tmp_path / "taken", 2)


def test_malformed_sequence_is_a_dataset_error(tmp_path, hpatches_folder):
    broken = tmp_path / "v_broken"
    broken.mkdir()
    for k in range(1, 7):
        (broken / f"{k}.ppm").write_bytes((hpatches_folder / "v_synth_001" / f"{k}.ppm").read_bytes())
    for k in range(2, 7):
        (broken / f"H_1_{k}").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(DatasetError, match="H_1_2"):
        load_sequence(broken)
    with pytest.raises(DatasetError, match="no i_"):
        list_sequences(tmp_path / "v_broken")


def test_resized_homography_maps_resized_points():
    H = np.array([[1.1, 0.05, 12.0], [-0.03, 0.95, -7.0], [1e-4, -2e-4, 1.0]])
    image_a = np.zeros((480, 640, 3), np.uint8)
    image_b = np.zeros((600, 800, 3), np.uint8)
    _, _, H_resized = resize_pair(image_a, image_b, H, (256, 320))
    points = np.array([[10.0, 20.0], [600.0, 400.0], [320.0, 240.0]])
    expected = warp_points(points, H) * [320 / 800, 256 / 600]
    assert np.allclose(warp_points(points * [320 / 640, 256 / 480], H_resized), expected)


def test_metrics_on_hand_made_pairs():
    H = np.eye(3)
    a = features([[10, 10], [50, 50]])
    b = features([[11, 10], [90, 90]])
    assert repeatability(a, b, H, (100, 100), epsilon_px=3) == pytest.approx(0.5)
    assert corner_error_px(H, H, (100, 100)) == 0.0
    shifted = np.array([[1, 0, 2.0], [0, 1, 0], [0, 0, 1]])
    assert corner_error_px(shifted, H, (100, 100)) == pytest.approx(2.0)
    # NN ranking by distance: correct, wrong, correct; three true correspondences -> (1 + 2/3) / 3.
    a = features([[10, 10], [30, 30], [50, 50]], descriptors=np.array([[1, 0, 0], [0, 0.28, 0.96], [0, 0.6, 0.8]]))
    b = features([[10, 10], [30.5, 30], [50, 51]], descriptors=np.eye(3))
    assert nn_average_precision(a, b, H) == pytest.approx((1 + 2 / 3) / 3)
    # a -> b: 2 of 3 nearest neighbours correct; b -> a: 1 of 3.
    assert matching_score(a, b, H) == pytest.approx((2 / 3 + 1 / 3) / 2)


def test_hamming_distances_match_opencv():
    rng = np.random.default_rng(3)
    bits_a = rng.integers(0, 256, (5, 32), dtype=np.uint8)
    bits_b = rng.integers(0, 256, (4, 32), dtype=np.uint8)
    ours = descriptor_distances(features(np.zeros((5, 2)), descriptors=bits_a, binary=True),
                                features(np.zeros((4, 2)), descriptors=bits_b, binary=True))
    theirs = [[cv2.norm(x, y, cv2.NORM_HAMMING) for y in bits_b] for x in bits_a]
    assert np.array_equal(ours, theirs)


def test_exact_points_and_perfect_matches_score_one(hpatches_folder):
    folders = list_sequences(hpatches_folder)
    result = evaluate_frontend(folders, lambda protocol: OracleFrontend(folders, protocol))
    assert result.repeatability == {"illumination": 1.0, "viewpoint": 1.0}
    assert result.homography_correctness["all"] == {"1": 1.0, "3": 1.0, "5": 1.0}
    assert result.nn_map["all"] == pytest.approx(1.0)
    assert result.matching_score["all"] == pytest.approx(1.0)
    assert result.pairs == {"illumination": 10, "viewpoint": 10}


def test_random_keypoints_score_near_chance(hpatches_folder):
    folders = list_sequences(hpatches_folder, 2)  # RANSAC on pure outliers runs all its iterations: keep it short
    result = evaluate_frontend(folders, lambda protocol: RandomFrontend(protocol.max_keypoints))
    # Measured: repeatability 0.10 / 0.11, no pair's homography within 5 px, NN mAP 0.0000, matching score 0.0001.
    assert result.repeatability["illumination"] < 0.2 and result.repeatability["viewpoint"] < 0.2
    assert result.homography_correctness["all"]["5"] <= 0.1
    assert result.nn_map["all"] < 0.05 and result.matching_score["all"] < 0.05


def test_orb_matches_well_under_illumination_changes(hpatches_folder):
    folders = [f for f in list_sequences(hpatches_folder) if f.name.startswith("i_")]
    result = evaluate_frontend(folders, lambda protocol: make_frontend("orb", num_features=protocol.max_keypoints))
    # Measured on this folder: repeatability 0.92, NN mAP 0.73, matching score 0.73, homography (eps 3) 0.9.
    assert 0.6 < result.repeatability["illumination"] <= 1.0
    assert 0.6 < result.nn_map["illumination"] <= 1.0
    assert 0.5 < result.matching_score["illumination"] <= 1.0
    assert result.homography_correctness["illumination"]["3"] >= 0.7
    assert result.pairs == {"illumination": 10, "viewpoint": 0}


def test_network_frontend_takes_the_protocol_budget_through_its_config():
    from yolopoint_ros.features.yolopoint import YoloPointFrontend
    from yolopoint_ros.model import build_model

    frontend = YoloPointFrontend(build_model("n", 1), ["car"], device="cpu")
    configured = with_protocol_settings(frontend, REPEATABILITY)
    assert (configured.config.max_keypoints, configured.config.nms_radius) == (300, 8)
    assert configured.config.detection_threshold == pytest.approx(0.015)
    assert frontend.config.max_keypoints == -1  # the original is left as it was
    assert configured.model is frontend.model
    assert with_protocol_settings(frontend, MATCHING).config.max_keypoints == 1000


def test_tool_makes_a_folder_and_prints_tables_and_json(tmp_path, capsys):
    out = tmp_path / "synthetic"
    assert main(["--make-synthetic", str(out), "--sequences", "2", "--seed", "3", "--image-size", "240", "320"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["i_synth_000", "v_synth_001"]
    capsys.readouterr()
    assert main([str(out), "--frontend", "orb", "--frontend", "sift"]) == 0
    text = capsys.readouterr().out
    assert "Repeatability (fraction of points re-detected within 3 px; SuperPoint protocol: 256x320, top 300 " \
           "points, NMS 8 px)" in text
    assert "(all pairs; SuperPoint protocol: 320x480, top 1000 points, NMS 8 px)" in text
    assert "H eps=1  H eps=3  H eps=5  NN mAP  M. score" in text
    assert "\norb " in text and "\nsift " in text
    assert main([str(out), "--frontend", "orb", "--max-sequences", "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["sequences"] == 1
    assert set(report["protocols"]) == {"repeatability", "matching"}
    (row,) = report["results"]
    assert set(row) == {"frontend", "repeatability", "homography_correctness", "nn_map", "matching_score", "pairs"}
    assert set(row["homography_correctness"]["all"]) == {"1", "3", "5"}
    assert main([str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_tool_hands_a_yolopoint_checkpoint_the_protocol_budget(tmp_path, hpatches_folder):
    import torch

    from yolopoint_ros.model import build_model, save_checkpoint
    from yolopoint_ros.tools.hpatches_eval import protocol_frontends

    torch.manual_seed(0)
    weights = tmp_path / "random_n.pth.tar"
    save_checkpoint(weights, build_model("n", 1), ["car"])
    frontend_for = protocol_frontends("yolopoint", str(weights), "cpu")
    sequence = load_sequence(hpatches_folder / "v_synth_001")
    # One pair only: a network pass on CPU costs about as much as a whole ORB evaluation.
    a, b, _ = resize_pair(sequence.images[0], sequence.images[1], sequence.homographies[0], REPEATABILITY.shape_hw)
    detected = frontend_for(REPEATABILITY).detect([a, b])
    assert [0 < len(f) <= REPEATABILITY.max_keypoints for f in detected] == [True, True]
    assert frontend_for(MATCHING).config.max_keypoints == MATCHING.max_keypoints
