"""The training pipeline: exact shape corners, homography warping, mosaic and labels, and smoke runs of
`yolopoint_train shapes / export / joint` that train, checkpoint, load and resume."""

import csv

import cv2
import numpy as np
import pytest
import torch

from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.data.kitti import KittiWriter, ObjectLabel
from yolopoint_ros.errors import ConfigError
from yolopoint_ros.features.postprocess import keypoint_heatmap
from yolopoint_ros.features.yolopoint_config import PACKAGE_SETTINGS
from yolopoint_ros.geometry import warp_points
from yolopoint_ros.model import build_model, load_checkpoint
from yolopoint_ros.tools.yolopoint_train import main
from yolopoint_ros.train.datasets import FolderSource, PairDataset, Sample, collate, mosaic, read_yolo_labels
from yolopoint_ros.train.export import ExportConfig, adapted_heatmap
from yolopoint_ros.train.homographies import sample_homography, valid_mask, warp_image
from yolopoint_ros.train.losses import DescriptorLossConfig, object_loss
from yolopoint_ros.train.shapes import PRIMITIVES, ShapesDataset, render_shapes
from yolopoint_ros.train.trainer import JointTask, ShapesTask, TrainConfig, Trainer

TINY = ["--img-size", "64x96", "--device", "cpu", "--log-every", "1000"]


# ------------------------------------------------------------------------------------------ shapes


def _traced_vertices(image: np.ndarray, inner_px: np.ndarray) -> np.ndarray:
    """Vertices of the region of the colour at inner_px, traced from the pixels alone."""
    u, v = np.rint(inner_px).astype(int)
    region = (np.abs(image.astype(int) - int(image[v, u])) < 20).astype(np.uint8)
    _, components = cv2.connectedComponents(region)
    region = (components == components[v, u]).astype(np.uint8)
    contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull = cv2.convexHull(max(contours, key=cv2.contourArea))
    return cv2.approxPolyDP(hull, 1.5, True).reshape(-1, 2).astype(float)


def test_polygon_corners_are_the_vertices_traced_in_the_image():
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(30):
        image, corners = render_shapes(rng, 96, 128, "polygon")
        if len(corners) == 0:
            continue
        traced = _traced_vertices(image, corners.mean(axis=0))
        distance = np.linalg.norm(corners[:, None] - traced[None], axis=2)
        # Measured over 50 polygons: every label within 2.3 px of a traced vertex (rasterised edges).
        assert distance.min(axis=1).max() < 3.0
        assert (distance.min(axis=0) < 3.0).mean() >= 0.8  # the tracer may split a long rasterised edge
        checked += 1
    assert checked >= 25


@pytest.mark.parametrize("primitive", [p for p in PRIMITIVES if p not in ("ellipses", "gaussian_noise")])
def test_every_labelled_corner_lies_on_an_intensity_edge(primitive):
    rng = np.random.default_rng(1)
    for _ in range(8):
        image, corners = render_shapes(rng, 96, 128, primitive)
        assert len(corners) > 0
        for u, v in np.rint(corners).astype(int):
            window = image[max(v - 3, 0):v + 4, max(u - 3, 0):u + 4].astype(int)
            assert window.max() - window.min() >= 30, f"{primitive} corner ({u}, {v}) in a flat region"


def test_ellipses_and_noise_have_no_corners_and_other_kinds_do():
    rng = np.random.default_rng(2)
    assert all(len(render_shapes(rng, 64, 96, p)[1]) == 0 for p in ("ellipses", "gaussian_noise") for _ in range(5))
    assert all(len(render_shapes(rng, 64, 96, "checkerboard")[1]) >= 9 for _ in range(5))


def test_shapes_items_are_reproducible_and_labelled_inside_the_valid_region():
    dataset = ShapesDataset(64, 96, seed=3)
    a, b, c = dataset[5], dataset[5], dataset[6]
    assert torch.equal(a["image"], b["image"]) and not torch.equal(a["image"], c["image"])
    assert a["image"].shape == (3, 64, 96) and a["image"].min() >= 0 and a["image"].max() <= 1
    labelled = sum(dataset[i]["keypoint_map"].sum() for i in range(20))
    assert labelled > 20
    item = dataset[7]
    assert (item["keypoint_map"] * (1 - item["valid_mask"])).sum() == 0


# ------------------------------------------------------------------------------------- homographies


def test_warped_points_land_where_the_warped_image_puts_them():
    rng = np.random.default_rng(4)
    hw = (96, 128)
    points = np.array([[20.0, 30], [64, 48], [100, 70], [40, 80]])
    for _ in range(5):
        H = sample_homography(rng, *hw)
        for point in points:
            image = np.zeros(hw, np.float32)
            image[int(point[1]), int(point[0])] = 1.0
            image = cv2.GaussianBlur(image, (0, 0), 2.0)  # a smooth blob survives the resampling
            warped = warp_image(image, H, hw)
            expected = warp_points(point[None], H)[0]
            if not (3 <= expected[0] < hw[1] - 3 and 3 <= expected[1] < hw[0] - 3):
                continue
            peak_v, peak_u = np.unravel_index(np.argmax(warped), hw)
            assert np.hypot(peak_u - expected[0], peak_v - expected[1]) <= 1.0


def test_warp_points_numpy_and_batched_torch_agree_and_the_inverse_undoes_it():
    rng = np.random.default_rng(5)
    H = np.stack([sample_homography(rng, 64, 96) for _ in range(3)])
    points = rng.uniform(0, 64, (3, 10, 2))
    batched = warp_points(torch.from_numpy(points), torch.from_numpy(H)).numpy()
    single = np.stack([warp_points(p, h) for p, h in zip(points, H, strict=True)])
    assert np.allclose(batched, single)
    back = np.stack([warp_points(p, np.linalg.inv(h)) for p, h in zip(single, H, strict=True)])
    assert np.allclose(back, points, atol=1e-6)


def test_sampled_homographies_see_only_image_pixels():
    rng = np.random.default_rng(6)
    for _ in range(20):
        H = sample_homography(rng, 64, 96)
        assert valid_mask((64, 96), H, (64, 96)).mean() > 0.99
        assert not np.allclose(H, np.eye(3))


# ------------------------------------------------------------------------------------ mosaic, labels


def test_mosaic_fills_the_canvas_and_keeps_each_box_in_its_own_tile():
    rng = np.random.default_rng(7)
    samples = []
    for k, grey in enumerate((60, 120, 180, 240)):
        image = np.full((100, 150, 3), grey, np.uint8)
        box = np.array([[k, 50, 30, 100, 70]], np.float32)  # a box in the middle of every image
        samples.append(Sample(image, np.array([[75.0, 50.0]], np.float32), box))
    for _ in range(5):
        out = mosaic(rng, samples, (64, 96))
        assert out.image.shape == (64, 96, 3) and out.image.min() > 0  # no padding anywhere
        for class_id, x0, y0, x1, y1 in out.boxes:
            inside = out.image[int(y0):int(np.ceil(y1)), int(x0):int(np.ceil(x1))]
            assert (inside == (60, 120, 180, 240)[int(class_id)]).all()
        for u, v in out.points_px:
            assert 0 <= u <= 95 and 0 <= v <= 63


def test_yolo_labels_become_pixel_boxes_and_batch_targets(tmp_path):
    label = tmp_path / "a.txt"
    label.write_text("1 0.5 0.25 0.2 0.5\n\n")
    boxes = read_yolo_labels(label, 200, 100, 3)
    assert boxes.tolist() == [[1, 80, 0, 120, 50]]
    assert read_yolo_labels(tmp_path / "missing.txt", 200, 100, 3).shape == (0, 5)
    items = [{"image": torch.zeros(3, 4, 4), "boxes": torch.from_numpy(boxes)},
             {"image": torch.zeros(3, 4, 4), "boxes": torch.zeros(0, 5)},
             {"image": torch.zeros(3, 4, 4), "boxes": torch.from_numpy(boxes)}]
    targets = collate(items)["targets"]
    assert targets.tolist() == [[0, 1, 100, 25, 40, 50], [2, 1, 100, 25, 40, 50]]


# ------------------------------------------------------------------------------------ smoke runs


class _Pool(torch.utils.data.Dataset):
    """The first n items of a dataset, over and over: a loss that must fall when the network learns."""

    def __init__(self, base, n):
        self.base, self.n = base, n

    def __len__(self):
        return self.n

    def __getitem__(self, position):
        return self.base[position % self.n]


def _log(path):
    with open(path / "log.csv") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _shapes_trainer(out, steps, checkpoint_every=4, warmup_steps=0):
    torch.manual_seed(0)
    dataset = _Pool(ShapesDataset(64, 96, seed=0, photometric=False), 2)
    config = TrainConfig(out, steps=steps, batch=2, lr=1e-3, device="cpu", checkpoint_every=checkpoint_every,
                         log_every=1000, warmup_steps=warmup_steps)
    return Trainer(build_model("n", 7), list(KITTI_CLASSES), ShapesTask(), ShapesTask.loss_names, dataset, config)


def test_shapes_training_lowers_the_detector_loss_and_resumes_exactly(tmp_path):
    trainer = _shapes_trainer(tmp_path, 8)
    trainer.run()
    rows = _log(tmp_path)
    losses = [row["det"] for row in rows]
    assert [row["step"] for row in rows] == list(range(1, 9))
    # Measured: 0.0190 over the first 3 steps, 0.0166 over the last 3 (a fixed pair of images).
    assert np.mean(losses[-3:]) < 0.95 * np.mean(losses[:3])
    for name in ("last.pth.tar", "best.pth.tar", "checkpoints/step_0000004.pth.tar",
                 "checkpoints/step_0000008.pth.tar"):
        model, info = load_checkpoint(tmp_path / name)
        assert info.variant == "n" and info.names == KITTI_CLASSES
        assert info.inference == PACKAGE_SETTINGS  # measured with the package's keypoint settings, not the official
    assert (tmp_path / "loss_curves.png").stat().st_size > 0

    # Resuming from step 4 recomputes steps 5..8 exactly and rewrites the log from there.
    again = _shapes_trainer(tmp_path, 8)
    again.resume(tmp_path / "checkpoints" / "step_0000004.pth.tar")
    again.run()
    resumed = _log(tmp_path)
    assert [row["step"] for row in resumed] == list(range(1, 9))
    assert [row["det"] for row in resumed] == pytest.approx(losses, rel=1e-5)


def test_shapes_command_writes_a_loadable_checkpoint_and_resume_continues(tmp_path):
    out = tmp_path / "run"
    assert main(["shapes", str(out), "--steps", "3", "--batch", "2", "--checkpoint-every", "2", *TINY]) == 0
    assert main(["shapes", str(out), "--steps", "5", "--batch", "2", "--checkpoint-every", "2", "--resume",
                 "--lr", "1e-4", *TINY]) == 0
    assert [row["step"] for row in _log(out)] == [1, 2, 3, 4, 5]
    assert [row["lr"] for row in _log(out)] == [1e-3] * 3 + [1e-4] * 2  # resuming with --lr steps it down
    payload = torch.load(out / "last.pth.tar", weights_only=True)
    assert payload["global_step"] == 5 and "optimizer_state_dict" in payload
    load_checkpoint(out / "last.pth.tar")
    assert main(["shapes", str(tmp_path / "none"), "--steps", "2", "--resume", *TINY]) == 2


def test_the_warm_up_raises_the_learning_rate_linearly_and_a_resume_goes_on_with_it(tmp_path):
    first = _shapes_trainer(tmp_path / "one", 1, warmup_steps=4)
    before = {k: v.clone() for k, v in first.model.named_parameters()}
    first.run()
    # Adam's first step moves every parameter with a gradient by its learning rate: here lr/4, not lr.
    moved = max((v - before[k]).abs().max().item() for k, v in first.model.named_parameters())
    assert moved == pytest.approx(1e-3 / 4, rel=0.01)

    trainer = _shapes_trainer(tmp_path / "run", 6, checkpoint_every=2, warmup_steps=4)
    trainer.run()
    rows = _log(tmp_path / "run")
    # The first step (step 0 of the optimiser) at lr/4, the middle of the warm-up at lr/2, lr from its end on.
    assert [row["lr"] for row in rows] == pytest.approx([0.25e-3, 0.5e-3, 0.75e-3, 1e-3, 1e-3, 1e-3])
    payload = torch.load(tmp_path / "run" / "last.pth.tar", weights_only=True)
    assert payload["warmup_steps"] == 4

    again = _shapes_trainer(tmp_path / "run", 6, checkpoint_every=2, warmup_steps=4)
    again.resume(tmp_path / "run" / "checkpoints" / "step_0000002.pth.tar")
    again.run()
    resumed = _log(tmp_path / "run")
    assert [row["lr"] for row in resumed] == pytest.approx([row["lr"] for row in rows])
    assert [row["det"] for row in resumed] == pytest.approx([row["det"] for row in rows], rel=1e-5)

    with pytest.raises(ConfigError, match="resume with --warmup-steps 4"):
        _shapes_trainer(tmp_path / "run", 6, warmup_steps=0).resume()


def test_the_warm_up_is_a_command_line_option_that_resume_keeps(tmp_path, capsys):
    out = tmp_path / "run"
    common = ["shapes", str(out), "--batch", "2", "--warmup-steps", "2", *TINY]
    assert main([*common, "--steps", "1"]) == 0
    assert main([*common, "--steps", "3", "--resume"]) == 0
    assert [row["lr"] for row in _log(out)] == pytest.approx([0.5e-3, 1e-3, 1e-3])
    assert main(["shapes", str(out), "--steps", "4", "--batch", "2", "--resume", *TINY]) == 2
    assert "trained with --warmup-steps 2" in capsys.readouterr().err
    assert main(["shapes", str(tmp_path / "bad"), "--warmup-steps", "-1", *TINY]) == 2
    assert "--warmup-steps -1: a number of steps" in capsys.readouterr().err


def test_adaptation_with_only_the_identity_is_the_plain_heatmap():
    torch.manual_seed(0)
    model = build_model("n", 7).eval()
    image = render_shapes(np.random.default_rng(8), 64, 96, "checkerboard")[0]
    single = adapted_heatmap(model, image, ExportConfig(num_homographies=1), np.random.default_rng(0))
    with torch.no_grad():
        plain = keypoint_heatmap(model(torch.from_numpy(image).float()[None, None].repeat(1, 3, 1, 1) / 255)["semi"])
    assert np.allclose(single, plain[0].numpy(), atol=1e-6)
    several = adapted_heatmap(model, image, ExportConfig(num_homographies=4), np.random.default_rng(0))
    assert several.shape == image.shape and np.isfinite(several).all() and not np.allclose(several, single)


def _write_shapes_folder(folder, count, seed=9):
    folder.mkdir()
    rng = np.random.default_rng(seed)
    corners = {}
    for i in range(count):
        image, points = render_shapes(rng, 72, 100, "checkerboard")  # not multiples of 32: export resizes
        cv2.imwrite(str(folder / f"{i:06d}.png"), image)
        corners[f"{i:06d}"] = points
    return corners


def _write_labelled_folder(root, count, labels):
    """root/images of shapes, root/points (their corners, as export writes them), root/labels (YOLO, the same
    `labels` text for every image)."""
    corners = _write_shapes_folder(root / "images", count)
    (root / "points").mkdir()
    (root / "labels").mkdir()
    for stem, points in corners.items():
        np.savez(root / "points" / f"{stem}.npz", points=points)
        (root / "labels" / f"{stem}.txt").write_text(labels)


def test_export_writes_pseudo_ground_truth_inside_each_image(tmp_path):
    torch.manual_seed(0)
    from yolopoint_ros.model import save_checkpoint

    save_checkpoint(tmp_path / "detector.pth.tar", build_model("n", 7), list(KITTI_CLASSES))
    _write_shapes_folder(tmp_path / "images", 2)
    args = ["export", str(tmp_path / "detector.pth.tar"), str(tmp_path / "images"), str(tmp_path / "points"),
            "--num-homographies", "3", "--threshold", "0.0", "--device", "cpu"]
    assert main(args) == 0
    for stem in ("000000", "000001"):
        with np.load(tmp_path / "points" / f"{stem}.npz") as data:
            points, scores = data["points"], data["scores"]
        assert points.ndim == 2 and points.shape[1] == 2 and len(points) == len(scores) > 0
        assert (points[:, 0] >= 0).all() and (points[:, 0] <= 99).all()
        assert (points[:, 1] >= 0).all() and (points[:, 1] <= 71).all()
        assert (np.diff(scores) <= 0).all()  # best first


def test_joint_trains_on_folders_with_boxes_then_fine_tunes_on_kitti_with_a_new_detect(tmp_path, capsys):
    _write_labelled_folder(tmp_path, 3, "1 0.5 0.5 0.4 0.5\n0 0.2 0.3 0.1 0.2\n0 0.8 0.7 0.1 0.2\n")
    folder_run = tmp_path / "folder_run"
    assert main(["joint", str(folder_run), "--images", str(tmp_path / "images"), "--points", str(tmp_path / "points"),
                 "--labels", str(tmp_path / "labels"), "--names", "box,ring", "--steps", "2", "--batch", "2",
                 "--class-balance", "0.5", *TINY]) == 0
    row = _log(folder_run)[-1]
    assert all(row[k] > 0 for k in ("det", "det_warp", "desc_corr", "box", "obj", "cls"))
    _, info = load_checkpoint(folder_run / "last.pth.tar")
    assert info.names == ("box", "ring")
    # Two boxes to one ring per image: the ring's classification loss weighs sqrt(2) times a box's, mean 1.
    balance = torch.load(folder_run / "last.pth.tar", weights_only=True)["class_balance"]
    assert balance["power"] == 0.5 and balance["counts"] == {"box": 6, "ring": 3}
    assert balance["weights"]["ring"] / balance["weights"]["box"] == pytest.approx(2 ** 0.5)
    assert (6 * balance["weights"]["box"] + 3 * balance["weights"]["ring"]) / 9 == pytest.approx(1.0)
    assert main(["joint", str(tmp_path / "refused"), "--images", str(tmp_path / "images"), "--points",
                 str(tmp_path / "points"), "--class-balance", "0.5", *TINY]) == 2  # no labels: nothing to count
    assert "--class-balance: the training labels hold no boxes to count" in capsys.readouterr().err

    # A KITTI-layout sequence with object labels: 7 classes, so the 2-class Detect layer is replaced, and
    # during the one frozen epoch (2 steps of batch 2 over 3 frames) nothing but Detect may change.
    writer = KittiWriter(tmp_path / "kitti", "00")
    for i in range(3):
        writer.write_image(i, 0, cv2.imread(str(tmp_path / "images" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE))
        writer.write_labels(i, [ObjectLabel(1, "Car", True, (20.0, 20.0, 60.0, 50.0))])
    writer.write_calib({"P0": np.hstack((np.eye(3), np.zeros((3, 1)))),
                        "P1": np.hstack((np.eye(3), [[-0.5], [0], [0]]))})
    writer.write_times(np.arange(3) * 0.1)
    kitti_run = tmp_path / "kitti_run"
    assert main(["joint", str(kitti_run), "--kitti", str(writer.path), "--points", str(tmp_path / "points"),
                 "--init", str(folder_run / "last.pth.tar"), "--freeze-backbone", "1", "--steps", "2",
                 "--batch", "2", *TINY]) == 0
    before = load_checkpoint(folder_run / "last.pth.tar")[0].state_dict()
    after, info = load_checkpoint(kitti_run / "last.pth.tar")
    assert info.names == KITTI_CLASSES
    changed = {k for k, v in after.state_dict().items() if not k.startswith("model.Detect.") and
               not torch.equal(v, before[k])}
    assert not changed
    assert _log(kitti_run)[-1]["lr"] == pytest.approx(1e-4)  # fine-tuning default with --init


def test_an_explicit_learning_rate_of_zero_is_kept_and_a_bad_one_is_refused(tmp_path, capsys):
    out = tmp_path / "frozen"
    assert main(["shapes", str(out), "--steps", "1", "--batch", "2", "--lr", "0", *TINY]) == 0
    assert [row["lr"] for row in _log(out)] == [0.0]  # not the 1e-3 default
    torch.manual_seed(0)  # main seeds the initial weights with --seed 0: lr 0 leaves them as they were built
    built = build_model("n", len(KITTI_CLASSES)).state_dict()
    trained = load_checkpoint(out / "last.pth.tar")[0].state_dict()
    assert all(torch.equal(trained[k], v) for k, v in built.items() if not k.endswith(("running_mean", "running_var",
                                                                                       "num_batches_tracked")))
    for lr in ("-1e-3", "nan", "inf"):
        assert main(["shapes", str(tmp_path / f"lr{lr}"), "--steps", "1", f"--lr={lr}", *TINY]) == 2
        assert f"--lr {float(lr)}: a finite learning rate, 0 or more" in capsys.readouterr().err
        assert not (tmp_path / f"lr{lr}").exists()
    assert main(["shapes", str(tmp_path / "micro"), "--steps", "1", "--batch", "2", "--micro-batch", "0", *TINY]) == 2
    assert "--micro-batch 0 must divide the 2 images" in capsys.readouterr().err


def test_the_class_weights_are_built_once_and_weigh_the_loss_as_the_weights_themselves(tmp_path):
    _write_labelled_folder(tmp_path, 2, "1 0.5 0.5 0.4 0.5\n0 0.2 0.3 0.1 0.2\n")
    dataset = PairDataset(FolderSource(tmp_path / "images", tmp_path / "points", tmp_path / "labels", 2), (64, 96),
                          mosaic_prob=0.0)
    batch = collate([dataset[0], dataset[1]])
    torch.manual_seed(0)
    model = build_model("n", 2)  # train mode: the raw Detect maps the loss takes
    weights = (0.6, 1.8)
    task = JointTask(class_weights=weights)
    with torch.no_grad():
        torch.manual_seed(1)  # the descriptor loss samples its pairs
        first = task(model, batch)
        tensor = task.class_weight_tensor
        torch.manual_seed(1)
        second = task(model, batch)
        unweighted = JointTask()(model, batch)
        objects = [m[:2] for m in model(torch.cat((batch["image"], batch["warped"])))["objects"]]
        detect = model.model.Detect
        _, expected = object_loss(objects, batch["targets"], detect.anchors, detect.stride, (64, 96),
                                  class_weights=torch.tensor(weights))
    assert task.class_weight_tensor is tensor  # not rebuilt by the second step
    assert first["cls"].item() == second["cls"].item() == expected["cls"].item()  # to the last digit
    assert first["total"].item() == second["total"].item()
    assert first["cls"].item() != unweighted["cls"].item()  # the weights do weigh the loss


@pytest.mark.parametrize(("settings", "flag"), [
    ({"desc_weight": -1.0}, "--w-desc"),
    ({"obj_weight": float("inf")}, "--w-obj"),
    ({"descriptor": DescriptorLossConfig(negative_margin=1.0)}, "--positive-margin"),
    ({"descriptor": DescriptorLossConfig(positive_margin=float("nan"))}, "--negative-margin"),
])
def test_the_joint_loss_refuses_unusable_weights_and_margins(settings, flag):
    with pytest.raises(ConfigError, match=flag):
        JointTask(**settings)
    assert JointTask(desc_weight=0.0, obj_weight=0.0).obj_weight == 0.0  # 0 leaves a loss out: allowed

