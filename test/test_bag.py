"""rosbag2 I/O and kitti_to_bag: real KITTI-format folders in, real bags on disk, read back two ways."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from yolopoint_ros.data.bag import (
    GROUND_TRUTH_TOPIC,
    TYPESTORE,
    BagReader,
    BagWriter,
    camera_info_topic,
    deserialize,
    image_msg,
    image_topic,
)
from yolopoint_ros.data.kitti import KITTI_EPOCH_S, KittiWriter
from yolopoint_ros.errors import BagError
from yolopoint_ros.geometry import quaternion_xyzw
from yolopoint_ros.tools import kitti_to_bag

# KITTI odometry sequence 00's calibration (P2/P3 are offset from camera 0, as in the dataset).
KITTI_00_CALIB = {
    "P0": [[718.856, 0, 607.1928, 0], [0, 718.856, 185.2157, 0], [0, 0, 1, 0]],
    "P1": [[718.856, 0, 607.1928, -386.1448], [0, 718.856, 185.2157, 0], [0, 0, 1, 0]],
    "P2": [[718.856, 0, 607.1928, 45.38225], [0, 718.856, 185.2157, -0.1130887], [0, 0, 1, 0.003779761]],
    "P3": [[718.856, 0, 607.1928, -337.2877], [0, 718.856, 185.2157, 2.369057], [0, 0, 1, 0.004915215]],
}
FRAMES = 4
EPOCH_NS = round(KITTI_EPOCH_S * 1e9)
HEIGHT, WIDTH = 24, 40


def write_tiny_kitti(root: Path, frames: int = FRAMES, seed: int = 0) -> Path:
    """A KITTI odometry folder with random gray and colour stereo images, calib, times and poses."""
    rng = np.random.default_rng(seed)
    writer = KittiWriter(root, "00")
    for i in range(frames):
        for cam in (0, 1):
            writer.write_image(i, cam, rng.integers(0, 256, (HEIGHT, WIDTH), dtype=np.uint8))
        for cam in (2, 3):
            writer.write_image(i, cam, rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8))
    writer.write_calib({k: np.array(v) for k, v in KITTI_00_CALIB.items()})
    writer.write_times(0.1 * np.arange(frames))
    poses = np.tile(np.eye(4), (frames, 1, 1))
    for i in range(frames):
        yaw = 0.05 * i
        poses[i, :3, :3] = [[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]]
        poses[i, :3, 3] = [0.1 * i, -0.01 * i, 1.2 * i]
    writer.write_poses(poses)
    return writer.path


@pytest.fixture(scope="module")
def kitti_seq(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_tiny_kitti(tmp_path_factory.mktemp("kitti"))


@pytest.fixture(scope="module")
def kitti_bag(kitti_seq: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bags") / "seq00"
    assert kitti_to_bag.main([str(kitti_seq), str(out), "--cameras", "both"]) == 0
    return out


def expected_pixels(seq: Path, index: int, cam: int) -> tuple[str, np.ndarray]:
    """(encoding, pixels as a ROS image carries them) read straight from the PNG."""
    png = str(seq / f"image_{cam}" / f"{index:06d}.png")
    if cam in (0, 1):
        return "mono8", cv2.imread(png, cv2.IMREAD_GRAYSCALE)
    return "rgb8", cv2.cvtColor(cv2.imread(png, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def test_kitti_to_bag_images_read_back_byte_identical_with_rosbags(kitti_seq: Path, kitti_bag: Path) -> None:
    with BagReader(kitti_bag) as reader:
        expected_topics = {image_topic(c) for c in range(4)} | {camera_info_topic(c) for c in range(4)}
        assert set(reader.topics) == expected_topics | {GROUND_TRUTH_TOPIC}
        assert all(t.message_count == FRAMES for t in reader.topics.values())
        images = [m for m in reader.messages(topics=[image_topic(c) for c in range(4)])]
    assert len(images) == 4 * FRAMES
    for msg in images:
        cam = [image_topic(c) for c in range(4)].index(msg.topic)
        image = deserialize(msg.data, msg.msgtype)
        index = round((msg.timestamp_ns - EPOCH_NS) / 1e8)  # times.txt is 0.1 s per frame, from the epoch
        encoding, pixels = expected_pixels(kitti_seq, index, cam)
        assert image.encoding == encoding
        assert (image.height, image.width, image.step) == (HEIGHT, WIDTH, pixels.strides[0])
        assert image.data.tobytes() == pixels.tobytes()
        assert (
            image.header.frame_id
            == ["camera_gray_left", "camera_gray_right", "camera_color_left", "camera_color_right"][cam]
        )
        assert image.header.stamp.sec * 10**9 + image.header.stamp.nanosec == msg.timestamp_ns


def test_kitti_to_bag_images_read_back_byte_identical_with_mcap_reader(
    kitti_seq: Path, kitti_bag: Path
) -> None:
    (mcap_file,) = kitti_bag.glob("*.mcap")
    seen = 0
    with mcap_file.open("rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            if not channel.topic.endswith("/image_raw"):
                continue
            cam = [image_topic(c) for c in range(4)].index(channel.topic)
            image = TYPESTORE.deserialize_cdr(message.data, schema.name)
            encoding, pixels = expected_pixels(kitti_seq, round((message.log_time - EPOCH_NS) / 1e8), cam)
            assert image.encoding == encoding
            assert image.data.tobytes() == pixels.tobytes()
            seen += 1
    assert seen == 4 * FRAMES


def test_camera_info_fields_come_from_calib(kitti_bag: Path) -> None:
    with BagReader(kitti_bag) as reader:
        infos = {
            m.topic: deserialize(m.data, m.msgtype)
            for m in reader.messages([camera_info_topic(c) for c in range(4)])
        }
    for cam in range(4):
        info = infos[camera_info_topic(cam)]
        P = np.array(KITTI_00_CALIB[f"P{cam}"])
        np.testing.assert_array_equal(info.p, P.reshape(-1))
        np.testing.assert_array_equal(info.k, P[:, :3].reshape(-1))
        np.testing.assert_array_equal(info.r, np.eye(3).reshape(-1))
        np.testing.assert_array_equal(info.d, np.zeros(5))
        assert info.distortion_model == "plumb_bob"
        assert (info.width, info.height) == (WIDTH, HEIGHT)
        assert info.header.frame_id == image_topic(cam).split("/")[2]


def test_ground_truth_odometry_holds_the_poses_file_in_rep103_axes(kitti_seq: Path, kitti_bag: Path) -> None:
    poses = np.loadtxt(kitti_seq.parent.parent / "poses" / "00.txt").reshape(-1, 3, 4)
    with BagReader(kitti_bag) as reader:
        odometry = [deserialize(m.data, m.msgtype) for m in reader.messages([GROUND_TRUTH_TOPIC])]
    assert len(odometry) == FRAMES
    # KITTI camera axes (x right, y down, z forward) -> x forward, y left, z up: (x, y, z) -> (z, -x, -y).
    axes = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)
    for T, odom in zip(poses, odometry, strict=True):
        assert (odom.header.frame_id, odom.child_frame_id) == ("world", "kitti_gt")
        p, q = odom.pose.pose.position, odom.pose.pose.orientation
        np.testing.assert_allclose([p.x, p.y, p.z], [T[2, 3], -T[0, 3], -T[1, 3]], atol=1e-12)
        np.testing.assert_allclose(rotation_from_xyzw(q.x, q.y, q.z, q.w), axes @ T[:, :3] @ axes.T, atol=1e-9)


def test_stamps_start_at_kittis_epoch_by_default(kitti_bag: Path) -> None:
    with BagReader(kitti_bag) as reader:
        first = next(iter(reader.messages([image_topic(0)])))
    assert first.timestamp_ns == EPOCH_NS  # 2011-10-03: no 1970 in Foxglove, no "latest" in tf2


def rotation_from_xyzw(x: float, y: float, z: float, w: float) -> np.ndarray:
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_quaternion_round_trips_every_branch_including_half_turns() -> None:
    rng = np.random.default_rng(1)
    rotvecs = [rng.normal(size=3) for _ in range(50)]
    rotvecs += [np.pi * axis for axis in np.eye(3)] + [np.zeros(3), [np.pi - 1e-9, 0, 0]]
    for rotvec in rotvecs:
        R, _ = cv2.Rodrigues(np.asarray(rotvec, dtype=float))
        q = quaternion_xyzw(R)
        assert abs(np.linalg.norm(q) - 1) < 1e-12 and q[3] >= 0
        np.testing.assert_allclose(rotation_from_xyzw(*q), R, atol=1e-9)


def test_sqlite3_storage_with_frame_range_and_epoch_offset(kitti_seq: Path, tmp_path: Path) -> None:
    out = tmp_path / "cut"
    argv = [str(kitti_seq), str(out), "--storage", "sqlite3", "--frames", "1:3", "--epoch-offset", "1000"]
    assert kitti_to_bag.main(argv) == 0
    assert list(out.glob("*.db3"))
    with BagReader(out) as reader:
        assert set(reader.topics) == {
            image_topic(0),
            image_topic(1),
            camera_info_topic(0),
            camera_info_topic(1),
            GROUND_TRUTH_TOPIC,
        }
        images = list(reader.messages([image_topic(0)]))
    assert [m.timestamp_ns for m in images] == [1000_100_000_000, 1000_200_000_000]
    _, pixels = expected_pixels(kitti_seq, 1, 0)
    assert deserialize(images[0].data, images[0].msgtype).data.tobytes() == pixels.tobytes()


def test_refuses_to_overwrite_without_force_and_replaces_with_it(
    kitti_seq: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "existing"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    assert kitti_to_bag.main([str(kitti_seq), str(out)]) == 1
    assert "--force" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "precious"
    assert kitti_to_bag.main([str(kitti_seq), str(out), "--force", "--frames", ":2"]) == 0
    assert not (out / "keep.txt").exists()
    with BagReader(out) as reader:
        assert reader.topics[image_topic(0)].message_count == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing"]  # no temporary folder left behind


def test_command_line_converts_with_a_progress_bar(kitti_seq: Path, tmp_path: Path) -> None:
    out = tmp_path / "cli"
    command = [
        sys.executable,
        "-m",
        "yolopoint_ros.tools.kitti_to_bag",
        str(kitti_seq),
        str(out),
        "--frames",
        ":2",
    ]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "2/2" in proc.stderr
    assert f"{image_topic(0)}: 2" in proc.stdout
    with BagReader(out) as reader:
        assert reader.message_count == 2 * 5  # two gray images, two camera infos, ground truth


def test_malformed_kitti_folder_is_named(
    kitti_seq: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    broken = tmp_path / "sequences" / "07"
    broken.mkdir(parents=True)
    (broken / "image_0").mkdir()
    cv2.imwrite(str(broken / "image_0" / "000000.png"), np.zeros((4, 4), np.uint8))
    (broken / "times.txt").write_text("0.0\n")
    assert kitti_to_bag.main([str(broken), str(tmp_path / "out")]) == 1
    assert "calib.txt" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    assert kitti_to_bag.main([str(kitti_seq), str(tmp_path / "out"), "--frames", "9:12"]) == 1
    assert "select no frame" in capsys.readouterr().err


def write_image_bag(path: Path, count: int, shape: tuple[int, int], seed: int = 0) -> list[bytes]:
    """A bag of random mono images on /camera/image_raw at 10 Hz; returns the CDR bytes written."""
    rng = np.random.default_rng(seed)
    data = []
    with BagWriter(path) as writer:
        for i in range(count):
            msg = image_msg(rng.integers(0, 256, shape, dtype=np.uint8), i * 100_000_000, "camera")
            writer.write("/camera/image_raw", i * 100_000_000, msg)
            data.append(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))
    return data


def write_truncated_image_bag(path: Path) -> list[bytes]:
    """A 10-image bag whose MCAP file is cut to 2/3 of its size (a writer killed mid-file); returns all written."""
    written = write_image_bag(path, count=10, shape=(500, 1000))  # 0.5 MB each: rosbags cuts 1 MiB chunks
    (mcap_file,) = path.glob("*.mcap")
    with mcap_file.open("r+b") as stream:
        stream.truncate(mcap_file.stat().st_size * 2 // 3)
    return written


def test_truncated_bag_yields_complete_chunks_then_raises_bag_error(tmp_path: Path) -> None:
    bag = tmp_path / "big"
    written = write_truncated_image_bag(bag)
    read = []
    with BagReader(bag) as reader, pytest.raises(BagError, match=str(bag)):
        for msg in reader.messages():
            read.append(msg.data)
    assert 0 < len(read) < len(written)
    assert read == written[: len(read)]


def test_garbage_is_a_bag_error_naming_the_path(tmp_path: Path) -> None:
    garbage = tmp_path / "noise.mcap"
    garbage.write_bytes(np.random.default_rng(2).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(BagError, match=str(garbage)), BagReader(garbage):
        pass
    with pytest.raises(BagError, match="no such bag"):
        BagReader(tmp_path / "missing")
    truncated_db = tmp_path / "cut.db3"
    truncated_db.write_bytes(b"SQLite format 3\x00" + bytes(100))
    with pytest.raises(BagError, match=str(truncated_db)), BagReader(truncated_db):
        pass


def test_writer_refuses_an_existing_path_and_unknown_storage(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="storage"):
        BagWriter(tmp_path / "x", storage="rosbag1")
    (tmp_path / "taken").mkdir()
    with pytest.raises(BagError, match="taken"):
        BagWriter(tmp_path / "taken")
