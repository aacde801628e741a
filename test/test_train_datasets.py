"""The paper's datasets in their own formats: COCO 2017 instances JSON and KITTI object label_2, written here as
tiny fixtures, read back exactly, refused with the file and the line when malformed, and trained on by `joint`;
ignored regions (DontCare, crowd) stay out of the objectness loss."""

import json
import re

import cv2
import numpy as np
import pytest
import torch

from yolopoint_ros.classes import IGNORED_REGION, KITTI_CLASSES
from yolopoint_ros.data.coco import read_instances
from yolopoint_ros.data.kitti_object import read_object_labels
from yolopoint_ros.errors import DatasetError
from yolopoint_ros.model import load_checkpoint
from yolopoint_ros.tools.yolopoint_train import main
from yolopoint_ros.train.datasets import CocoSource, KittiObjectSource, PairDataset, collate
from yolopoint_ros.train.losses import object_loss

TINY = ["--img-size", "64x96", "--device", "cpu", "--log-every", "1000", "--steps", "1", "--batch", "2"]
SIZE_WH = (128, 96)

# (file stem, [(category id, [x, y, w, h], iscrowd)]): categories out of id order and with a gap, as COCO's are.
COCO_CATEGORIES = [{"id": 18, "name": "dog", "supercategory": "animal"},
                   {"id": 1, "name": "person", "supercategory": "person"},
                   {"id": 3, "name": "car", "supercategory": "vehicle"}]
COCO_IMAGES = {"000000000139": [(1, [10.5, 20.25, 30.0, 40.5], 0), (18, [60.0, 5.0, 20.75, 10.0], 0),
                                (1, [0.0, 50.0, 40.0, 30.0], 1)],
               "000000000285": [(3, [100.0, 60.0, 27.0, 35.5], 0)],
               "000000000632": []}


def _images(folder, stems):
    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for stem in stems:
        cv2.imwrite(str(folder / f"{stem}.png"), rng.integers(0, 255, (SIZE_WH[1], SIZE_WH[0], 3), np.uint8))


def _points(folder, stems):
    folder.mkdir()
    for stem in stems:
        np.savez(folder / f"{stem}.npz", points=np.array([[20.0, 30.0], [70.0, 40.0]], np.float32))


def _write_coco(root):
    _images(root / "train2017", COCO_IMAGES)
    images, annotations = [], []
    for image_id, (stem, objects) in enumerate(COCO_IMAGES.items(), start=1):
        images.append({"id": image_id, "file_name": f"{stem}.png", "width": SIZE_WH[0], "height": SIZE_WH[1]})
        for category_id, bbox, crowd in objects:
            annotations.append({"id": 900 + len(annotations), "image_id": image_id, "category_id": category_id,
                                "bbox": bbox, "area": bbox[2] * bbox[3], "iscrowd": crowd, "segmentation": []})
    (root / "annotations").mkdir()
    path = root / "annotations" / "instances_train2017.json"
    path.write_text(json.dumps({"info": {}, "licenses": [], "images": images, "annotations": annotations,
                                "categories": COCO_CATEGORIES}, indent=1))
    return path


def test_coco_instances_give_the_class_list_by_id_and_every_box_exactly_crowds_ignored(tmp_path):
    instances = read_instances(_write_coco(tmp_path / "coco"))
    assert instances.names == ("person", "car", "dog")
    index = {1: 0, 3: 1, 18: 2}
    for entry, (stem, objects) in zip(instances.images, COCO_IMAGES.items(), strict=True):
        expected = [[IGNORED_REGION if crowd else index[c], x, y, x + w, y + h] for c, (x, y, w, h), crowd in objects]
        assert entry.file_name == f"{stem}.png" and (entry.width, entry.height) == SIZE_WH
        assert entry.boxes.shape == (len(objects), 5) and entry.boxes.tolist() == expected
    source = CocoSource(tmp_path / "coco", "train2017", _points_for(tmp_path, COCO_IMAGES))
    assert source[0].boxes.tolist() == instances.images[0].boxes.tolist() and source[0].image.shape == (96, 128, 3)


def _points_for(tmp_path, stems):
    _points(tmp_path / "points", stems)
    return tmp_path / "points"


@pytest.mark.parametrize(("text", "where"), [
    ('{"images": [], "annotations": [\n  {"id": 1,,}]}', ":2:12: not valid JSON"),
    ('{"images": [], "annotations": []}', "no 'categories' list"),
    ('{"images": [{"id": 1, "file_name": "a.png", "width": 9, "height": 9}], "categories": [{"id": 1, "name": "a"}],'
     ' "annotations": [{"id": 7, "image_id": 1, "category_id": 1, "bbox": [1, 2, 3]}]}',
     "annotations[0] (id 7): bbox [1, 2, 3] must be [x, y, width, height]"),
    ('{"images": [], "categories": [{"id": 1, "name": "a"}],'
     ' "annotations": [{"id": 7, "image_id": 5, "category_id": 1, "bbox": [1, 2, 3, 4]}]}',
     "annotations[0] (id 7): image_id 5 is not in 'images'"),
])
def test_a_bad_coco_file_is_refused_naming_the_file_and_the_place(tmp_path, text, where):
    path = tmp_path / "instances_val2017.json"
    path.write_text(text)
    with pytest.raises(DatasetError, match=f"^{re.escape(str(path))}.*{re.escape(where)}"):
        read_instances(path)
    with pytest.raises(DatasetError, match="not found"):
        read_instances(tmp_path / "missing.json")


# KITTI object label_2 lines: type truncated occluded alpha x_min y_min x_max y_max h w l x y z rotation_y
KITTI_LABELS = {
    "000000": ["Car 0.00 0 -1.58 12.50 30.25 60.00 70.75 1.52 1.63 3.88 -0.61 1.68 12.30 -1.62",
               "Pedestrian 0.00 1 0.21 80.00 10.00 95.50 60.00 1.72 0.55 0.91 2.10 1.60 15.20 0.35",
               "DontCare -1 -1 -10 100.00 20.00 127.00 40.00 -1 -1 -1 -1000 -1000 -1000 -10"],
    "000001": ["Person_sitting 0.00 0 1.00 5.00 5.00 25.00 45.00 1.20 0.60 0.80 1.00 1.50 9.00 1.10",
               "Tram 0.30 2 -2.00 40.00 12.00 120.00 80.00 3.60 2.50 15.00 4.00 1.60 30.00 -1.80"],
}


def _write_kitti_object(split_dir):
    _images(split_dir / "image_2", KITTI_LABELS)
    (split_dir / "label_2").mkdir()
    for stem, lines in KITTI_LABELS.items():
        (split_dir / "label_2" / f"{stem}.txt").write_text("".join(line + "\n" for line in lines))


def test_kitti_object_labels_give_the_seven_classes_and_dontcare_as_ignored_regions_exactly(tmp_path):
    split_dir = tmp_path / "data_object" / "training"
    _write_kitti_object(split_dir)
    for stem, lines in KITTI_LABELS.items():
        expected = []
        for line in lines:
            kind, *fields = line.split()
            class_id = KITTI_CLASSES.index(kind) if kind in KITTI_CLASSES else IGNORED_REGION
            expected.append([class_id, *(float(v) for v in fields[3:7])])
        assert read_object_labels(split_dir / "label_2" / f"{stem}.txt").tolist() == expected
    source = KittiObjectSource(split_dir, _points_for(tmp_path, KITTI_LABELS))
    assert len(source) == 2 and source[1].boxes[:, 0].tolist() == [IGNORED_REGION, KITTI_CLASSES.index("Tram")]


@pytest.mark.parametrize(("line", "message"), [
    ("Car 0.00 0 -1.58 12.50 30.25 60.00 70.75 1.52 1.63 3.88 -0.61 1.68 12.30", "14 fields"),
    ("Bus 0.00 0 -1.58 12.50 30.25 60.00 70.75 1.52 1.63 3.88 -0.61 1.68 12.30 -1.62", "unknown type 'Bus'"),
    ("Car 0.00 0 -1.58 12.50 x 60.00 70.75 1.52 1.63 3.88 -0.61 1.68 12.30 -1.62", "could not convert"),
    ("Car 0.00 0 -1.58 62.50 30.25 60.00 70.75 1.52 1.63 3.88 -0.61 1.68 12.30 -1.62", "x_min <= x_max"),
])
def test_a_bad_kitti_label_line_is_refused_naming_the_file_and_the_line(tmp_path, line, message):
    path = tmp_path / "000007.txt"
    path.write_text(KITTI_LABELS["000000"][0] + "\n\n" + line + "\n")
    with pytest.raises(DatasetError, match=f"^{re.escape(str(path))}:3: .*{message}"):
        read_object_labels(path)
    with pytest.raises(DatasetError, match="000008.txt: KITTI label file not found"):
        read_object_labels(tmp_path / "000008.txt")


def test_joint_trains_on_coco_with_its_class_list_and_kitti_object_pairs_carry_the_ignored_regions(tmp_path, capsys,
                                                                                                   one_thread):
    _write_coco(tmp_path / "coco")
    _points(tmp_path / "coco_points", COCO_IMAGES)
    assert main(["joint", str(tmp_path / "coco_run"), "--coco", str(tmp_path / "coco"), "--points",
                 str(tmp_path / "coco_points"), *TINY]) == 0
    assert load_checkpoint(tmp_path / "coco_run" / "last.pth.tar")[1].names == ("person", "car", "dog")
    assert main(["joint", str(tmp_path / "x"), "--coco", str(tmp_path / "coco"), "--points",
                 str(tmp_path / "coco_points"), "--names", "a,b", *TINY]) == 2
    assert main(["joint", str(tmp_path / "y"), "--kitti-object", str(tmp_path / "training"), "--points",
                 str(tmp_path / "coco_points"), *TINY]) == 2
    assert "training/image_2: not found; pass the KITTI object 'training' folder" in capsys.readouterr().err
    _write_kitti_object(tmp_path / "training")
    pairs = PairDataset(KittiObjectSource(tmp_path / "training", _points_for(tmp_path, KITTI_LABELS)), (64, 96),
                        mosaic_prob=0.0)
    classes = {int(c) for p in range(6) for c in collate([pairs[p]])["targets"][:, 1]}
    assert classes <= {IGNORED_REGION, *range(len(KITTI_CLASSES))} and IGNORED_REGION in classes


def test_an_ignored_region_takes_its_cells_out_of_the_objectness_loss_and_nothing_else():
    torch.manual_seed(0)
    anchors = torch.tensor([[[1.25, 1.6], [2.0, 3.75], [4.1, 2.9]]] * 3)
    strides = torch.tensor([8.0, 16.0, 32.0])
    maps = [torch.randn(1, 3, 64 // int(s), 96 // int(s), 5 + 2) + torch.tensor([0, 0, 0, 0, 3.0, 0, 0])
            for s in strides]  # every cell says "object" with confidence
    car = torch.tensor([[0, 1, 30.0, 30.0, 20.0, 16.0]])
    everywhere = torch.tensor([[0, IGNORED_REGION, 48.0, 32.0, 96.0, 64.0]])
    nowhere = torch.tensor([[0, IGNORED_REGION, 500.0, 500.0, 4.0, 4.0]])
    _, plain = object_loss(maps, car, anchors, strides, (64, 96))
    _, ignored = object_loss(maps, torch.cat((car, everywhere)), anchors, strides, (64, 96))
    _, outside = object_loss(maps, torch.cat((car, nowhere)), anchors, strides, (64, 96))
    assert ignored["obj"] < 0.2 * plain["obj"]  # only the car's own cells are left
    assert ignored["box"] == plain["box"] and ignored["cls"] == plain["cls"]
    assert outside["obj"] == plain["obj"] and outside["box"] == plain["box"]
