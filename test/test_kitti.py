"""KITTI folder reader/writer: file round trips, the sequence accessors, and one clear error per malformed case."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.data.kitti import (
    KittiSequence,
    KittiWriter,
    ObjectLabel,
    read_calib,
    read_labels,
    read_times,
    write_calib,
    write_labels,
    write_times,
)
from yolopoint_ros.errors import DatasetError
from yolopoint_ros.tools.vo_offline import kitti_frame

FX, CX, CY, BASELINE = 718.856, 607.1928, 185.2157, 0.537
P0 = np.array([[FX, 0, CX, 0], [0, FX, CY, 0], [0, 0, 1, 0]], dtype=float)
P1 = P0.copy()
P1[0, 3] = -FX * BASELINE
W, H, N = 40, 24, 5


def _poses(n: int) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = np.arange(n) * 1.0
    return poses


def _labels(i: int) -> list[ObjectLabel]:
    return [ObjectLabel(7, "Car", True, (1.0 + i, 2.5, 20.25, 18.0)), ObjectLabel(3, "Pedestrian", False,
                                                                                   (0.0, 0.0, 4.5, 9.125))]


@pytest.fixture
def sequence_root(tmp_path: Path) -> Path:
    writer = KittiWriter(tmp_path, "04")
    rng = np.random.default_rng(0)
    for i in range(N):
        for cam in (0, 1):
            writer.write_image(i, cam, rng.integers(0, 255, (H, W), dtype=np.uint8))
        for cam in (2, 3):
            writer.write_image(i, cam, rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
        writer.write_labels(i, _labels(i) if i != 2 else [])
    writer.write_calib({"P0": P0, "P1": P1, "P2": P0, "P3": P1})
    writer.write_times(np.arange(N) * 0.1)
    writer.write_poses(_poses(N))
    return tmp_path


def test_calib_round_trip_ignores_unknown_keys(tmp_path: Path) -> None:
    path = tmp_path / "calib.txt"
    write_calib(path, {"P0": P0, "P1": P1})
    with path.open("a") as f:
        f.write("Tr: " + " ".join(["1"] * 12) + "\n")
    calib = read_calib(path)
    assert sorted(calib) == ["P0", "P1"]
    np.testing.assert_allclose(calib["P1"], P1, rtol=1e-12)


def test_times_and_labels_round_trip(tmp_path: Path) -> None:
    write_times(tmp_path / "times.txt", [0.0, 0.1, 0.2, 123.456])
    np.testing.assert_allclose(read_times(tmp_path / "times.txt"), [0.0, 0.1, 0.2, 123.456], rtol=1e-6)
    write_labels(tmp_path / "l.txt", _labels(0))
    assert read_labels(tmp_path / "l.txt") == _labels(0)
    write_labels(tmp_path / "empty.txt", [])
    assert read_labels(tmp_path / "empty.txt") == []


_coordinate = st.floats(0, 2000, allow_nan=False).map(lambda v: round(v, 3))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 10**6), st.sampled_from(KITTI_CLASSES), st.booleans(), _coordinate,
                          _coordinate, _coordinate, _coordinate), max_size=6),
       st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=12, max_size=12))
def test_any_labels_and_calib_round_trip(tmp_path_factory, rows, numbers) -> None:
    folder = tmp_path_factory.mktemp("rt")
    labels = [ObjectLabel(t, c, m, (min(a, b), min(y, z), max(a, b), max(y, z))) for t, c, m, a, y, b, z in rows]
    write_labels(folder / "l.txt", labels)
    assert read_labels(folder / "l.txt") == labels
    P = np.array(numbers).reshape(3, 4)
    write_calib(folder / "calib.txt", {"P0": P, "P1": P})
    np.testing.assert_allclose(read_calib(folder / "calib.txt")["P0"], P, rtol=1e-11, atol=1e-300)


def test_sequence_accessors(sequence_root: Path) -> None:
    seq = KittiSequence(sequence_root / "sequences" / "04")
    assert seq.name == "04" and len(seq) == N
    assert (seq.camera.width, seq.camera.height) == (W, H)
    assert seq.camera.fx == pytest.approx(FX) and seq.camera.baseline_m == pytest.approx(BASELINE)
    assert seq.color_camera is not None and seq.color_camera.baseline_m == pytest.approx(BASELINE)
    assert seq.image(1, 0).shape == (H, W) and seq.image(1, 3).shape == (H, W, 3)
    assert seq.poses_path == sequence_root / "poses" / "04.txt"
    np.testing.assert_allclose(seq.poses, _poses(N), atol=1e-9)
    boxes = seq.gt_boxes(0)
    assert boxes.dtype == np.float32 and boxes.shape == (2, 6)
    assert boxes[0, 5] == KITTI_CLASSES.index("Car") and boxes[1, 5] == KITTI_CLASSES.index("Pedestrian")
    assert np.all(boxes[:, 4] == 1.0)
    assert seq.labels(2) == [] and seq.gt_boxes(2).shape == (0, 6)
    frame = kitti_frame(seq, 3)
    assert frame.index == 3 and frame.stamp_s == pytest.approx(0.3) and frame.right is not None
    assert frame.gt_boxes is not None and len(frame.gt_boxes) == 2
    assert kitti_frame(seq, 3, stereo=False).right is None


def test_frames_slice_cuts_every_accessor(sequence_root: Path) -> None:
    full = KittiSequence(sequence_root / "sequences" / "04")
    part = KittiSequence(sequence_root / "sequences" / "04", frames=slice(2, 5))
    assert len(part) == 3
    np.testing.assert_allclose(part.times, [0.2, 0.3, 0.4])
    np.testing.assert_allclose(part.poses, full.poses[2:5])
    assert kitti_frame(part, 1).index == 3
    np.testing.assert_array_equal(part.image(0, 1), full.image(2, 1))
    assert part.labels(1) == full.labels(3)


def test_sequence_without_labels_or_poses(sequence_root: Path) -> None:
    seq_dir = sequence_root / "sequences" / "04"
    for f in (seq_dir / "labels").iterdir():
        f.unlink()
    (seq_dir / "labels").rmdir()
    (sequence_root / "poses" / "04.txt").unlink()
    seq = KittiSequence(seq_dir)
    assert seq.poses is None and seq.poses_path is None
    assert seq.labels(0) == [] and kitti_frame(seq, 0).gt_boxes is None


@pytest.mark.parametrize(
    ("case", "expected_in_message"),
    [
        ("missing_folder", "sequences/99"),
        ("missing_image_0", "image_0"),
        ("calib_missing_p1", "calib.txt"),
        ("calib_wrong_count", "calib.txt"),
        ("calib_not_number", "calib.txt"),
        ("times_short", "times.txt"),
        ("missing_image", "image_1/000003.png"),
        ("unreadable_image", "image_0/000000.png"),
        ("empty_image", "image_2/000001.png"),
        ("bad_label_class", "labels/000001.txt"),
    ],
)
def test_malformed_sequence_names_the_file(sequence_root: Path, case: str, expected_in_message: str) -> None:
    seq = sequence_root / "sequences" / "04"
    calib = seq / "calib.txt"
    if case == "missing_folder":
        seq = seq.parent / "99"
    elif case == "missing_image_0":
        for f in (seq / "image_0").iterdir():
            f.unlink()
        (seq / "image_0").rmdir()
    elif case == "calib_missing_p1":
        calib.write_text("\n".join(line for line in calib.read_text().splitlines() if not line.startswith("P1")))
    elif case == "calib_wrong_count":
        calib.write_text(calib.read_text().replace("P1:", "P1: 1.0"))
    elif case == "calib_not_number":
        calib.write_text(calib.read_text().replace("P0: ", "P0: abc "))
    elif case == "times_short":
        (seq / "times.txt").write_text("0.0\n0.1\n")
    elif case == "missing_image":
        (seq / "image_1" / "000003.png").unlink()
    elif case == "unreadable_image":
        (seq / "image_0" / "000000.png").write_bytes(b"not a png at all")
    elif case == "empty_image":
        (seq / "image_2" / "000001.png").write_bytes(b"")
    elif case == "bad_label_class":
        (seq / "labels" / "000001.txt").write_text("Spaceship 1 1 0 0 3 3\n")
    with pytest.raises(DatasetError, match=expected_in_message):
        kitti_frame(KittiSequence(seq), 1)


def test_unreadable_later_image_raises_on_access(sequence_root: Path) -> None:
    seq_dir = sequence_root / "sequences" / "04"
    (seq_dir / "image_0" / "000004.png").write_bytes(b"garbage")
    seq = KittiSequence(seq_dir)
    with pytest.raises(DatasetError, match="image_0/000004.png"):
        seq.image(4)


def test_writer_leaves_no_partial_files(sequence_root: Path) -> None:
    seq_dir = sequence_root / "sequences" / "04"
    leftovers = [p for p in sequence_root.rglob("*") if "partial" in p.name]
    assert leftovers == []
    # A written PNG reads back bit-exactly (lossless).
    image = np.arange(W * H, dtype=np.uint8).reshape(H, W)
    KittiWriter(sequence_root, "04").write_image(0, 0, image)
    np.testing.assert_array_equal(cv2.imread(str(seq_dir / "image_0" / "000000.png"), cv2.IMREAD_GRAYSCALE), image)
