"""ORB and SIFT frontends: the Frontend contract, grid bucketing, RootSIFT, mono/BGR input, bad input."""

import cv2
import numpy as np
import pytest

from yolopoint_ros.errors import ConfigError, InputError
from yolopoint_ros.features.classical import OrbFrontend, SiftFrontend, bucket_select
from yolopoint_ros.features.factory import make_frontend


def street_like_image(seed: int = 0, height: int = 188, width: int = 620) -> np.ndarray:
    """Random rectangles and blobs on a noisy background: corners at many scales."""
    rng = np.random.default_rng(seed)
    image = rng.normal(110, 6, (height, width)).clip(0, 255).astype(np.uint8)
    for _ in range(150):
        x, y = int(rng.integers(0, width)), int(rng.integers(0, height))
        w, h = int(rng.integers(4, 40)), int(rng.integers(4, 30))
        cv2.rectangle(image, (x, y), (x + w, y + h), int(rng.integers(0, 256)), -1)
    return cv2.GaussianBlur(image, (3, 3), 0.8)


@pytest.mark.parametrize("frontend", [OrbFrontend(num_features=500), SiftFrontend(num_features=500)],
                         ids=["orb", "sift"])
def test_frontend_contract(frontend):
    gray = street_like_image()
    features = frontend.detect([gray, gray[:, ::-1].copy()])
    assert len(features) == 2
    for f in features:
        assert 100 < len(f) <= 500 + 50  # SIFT may add a second orientation to a keypoint
        assert f.keypoints_px.dtype == np.float32 and f.keypoints_px.shape == (len(f), 2)
        assert f.scores.dtype == np.float32 and np.all(np.isfinite(f.scores)) and f.scores.max() > 0
        assert f.boxes.shape == (0, 6)
        assert np.all((f.keypoints_px >= 0) & (f.keypoints_px < [gray.shape[1], gray.shape[0]]))
    assert frontend.class_names == ()


def test_orb_descriptors_are_packed_bits():
    features = OrbFrontend(num_features=300).detect([street_like_image()])[0]
    assert features.binary
    assert features.descriptors.dtype == np.uint8 and features.descriptors.shape == (len(features), 32)


def test_sift_descriptors_are_rootsift_unit_rows():
    features = SiftFrontend(num_features=300).detect([street_like_image()])[0]
    assert not features.binary
    assert features.descriptors.dtype == np.float32 and features.descriptors.shape[1] == 128
    np.testing.assert_allclose(np.linalg.norm(features.descriptors, axis=1), 1.0, atol=1e-5)
    assert np.all(features.descriptors >= 0)


@pytest.mark.parametrize("frontend_class", [OrbFrontend, SiftFrontend])
def test_bgr_input_gives_the_same_features_as_its_gray_image(frontend_class):
    bgr = np.dstack([street_like_image(1)] * 3)
    gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    from_bgr, from_gray = frontend_class(num_features=300).detect([bgr, gray])
    np.testing.assert_array_equal(from_bgr.keypoints_px, from_gray.keypoints_px)
    np.testing.assert_array_equal(from_bgr.descriptors, from_gray.descriptors)


@pytest.mark.parametrize("frontend", [OrbFrontend(), SiftFrontend()], ids=["orb", "sift"])
def test_black_image_gives_no_keypoints(frontend):
    features = frontend.detect([np.zeros((120, 160), np.uint8)])[0]
    assert len(features) == 0
    assert features.descriptors.shape[1] == (32 if frontend.name == "orb" else 128)


def test_bad_images_are_refused_with_the_fix():
    with pytest.raises(InputError, match="uint8"):
        OrbFrontend().detect([np.zeros((10, 10), np.float32)])
    with pytest.raises(InputError, match="BGR"):
        SiftFrontend().detect([np.zeros((10, 10, 4), np.uint8)])
    with pytest.raises(ConfigError):
        OrbFrontend(num_features=0)


def test_bucketing_spreads_keypoints_over_weakly_textured_regions():
    # Strong texture on the left half, faint texture on the right half.
    image = street_like_image(2).astype(np.float32)
    image[:, 310:] = 110 + (image[:, 310:] - 110) * 0.2
    image = image.clip(0, 255).astype(np.uint8)
    bucketed = OrbFrontend(num_features=500).detect([image])[0]
    plain = OrbFrontend(num_features=500, grid_rows=1, grid_cols=1, oversample=1.0).detect([image])[0]
    right_share = (bucketed.keypoints_px[:, 0] >= 310).mean()
    plain_share = (plain.keypoints_px[:, 0] >= 310).mean()
    # measured: bucketed 0.44, plain 0.037 of the keypoints in the faint half
    assert right_share > 0.3
    assert right_share > 5 * plain_share


def test_bucket_select_takes_cells_round_robin_strongest_first():
    keypoints = np.array([[10, 10], [20, 20], [30, 30], [110, 10], [190, 90]], np.float32)
    scores = np.array([1.0, 3.0, 2.0, 5.0, 4.0], np.float32)
    # 2×2 grid over 200×100 px; cell (0, 0) holds the first three candidates, cells (0, 1), (1, 1) one each.
    # Round 1 takes each cell's best (3: 5.0, 4: 4.0, 1: 3.0), round 2 cell (0, 0)'s second (2: 2.0).
    assert bucket_select(keypoints, scores, (100, 200), 2, 2, 2).tolist() == [3, 4]
    assert bucket_select(keypoints, scores, (100, 200), 2, 2, 3).tolist() == [1, 3, 4]
    assert bucket_select(keypoints, scores, (100, 200), 2, 2, 4).tolist() == [1, 2, 3, 4]
    assert bucket_select(keypoints, scores, (100, 200), 2, 2, 9).tolist() == [0, 1, 2, 3, 4]


def test_factory_names():
    assert make_frontend("orb").name == "orb"
    assert make_frontend("sift", num_features=100).name == "sift"
    with pytest.raises(ConfigError, match="unknown frontend"):
        make_frontend("akaze")
