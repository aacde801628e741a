"""The bad-input corpus: broken files made from a small valid world, and the cases that give them to the console
scripts of setup.py. Adding a case is one line in CASES; `python test/bad_input.py` lists the cases per command.

A case's arguments name corpus files as {placeholders} (the names build_corpus returns); {out} is the case's own
scratch folder, which holds `a_file` (a file where a folder is expected), `readonly/` (a folder without write
permission) and `existing/` (an output that exists), and must look the same after the case: a refusal leaves
nothing behind.
"""

from __future__ import annotations

import ast
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # `python test/bad_input.py` from a checkout

from yolopoint_ros.data.kitti import KittiSequence  # noqa: E402
from yolopoint_ros.data.synth.world import build_world, write_world  # noqa: E402
from yolopoint_ros.eval.hpatches_synth import make_hpatches_like  # noqa: E402
from yolopoint_ros.model.weights import BUNDLED_WEIGHTS  # noqa: E402
from yolopoint_ros.tools.kitti_to_bag import convert  # noqa: E402

KINDS = ("missing path", "folder for a file", "file for a folder", "empty file", "binary garbage", "truncated file",
         "wrong column count", "non-finite value", "wrong image size", "wrong image encoding", "unreadable",
         "output in a read-only folder", "output under a file", "existing output", "full disk", "bad value",
         "malformed file")
EXIT_STATUS = {"vo_node": 2}  # issue 19: the node's start-up refusals exit with 2 (other commands: non-zero)
FULL_DISK_BYTES = 512  # RLIMIT_FSIZE of a full-disk case: every output of the corpus is larger


@dataclass(frozen=True)
class Case:
    """One refusal: `command ARGS` must exit non-zero with one stderr line that holds `names` (the file, and
    `:line` where there is one). `full_disk` runs it under a file-size limit; `file_modes` cases rely on file
    modes, which root ignores."""

    command: str
    kind: str
    args: str
    names: str
    full_disk: bool = False
    file_modes: bool = False
    keeps: str = ""  # outputs written as the run goes, which may stay: the harness checks they hold whole lines

    @property
    def id(self) -> str:
        return f"{self.command}: {self.kind}: {self.args}"


# Trajectories are flushed per frame (ARCHITECTURE.md, Files): a run that stops keeps its finished frames, whole lines.
TRAJECTORY = "{out}/t.txt {out}/t_times.txt"
CASES: tuple[Case, ...] = (
    # kitti_eval: pose files, stamps files, the plot
    Case("kitti_eval", "missing path", "--gt {poses} --est {missing}", "{missing}: not found"),
    Case("kitti_eval", "folder for a file", "--gt {folder} --est {poses}", "{folder}: is a folder"),
    Case("kitti_eval", "empty file", "--gt {poses} --est {empty}", "{empty}: no poses"),
    Case("kitti_eval", "binary garbage", "--gt {poses} --est {garbage}", "{garbage}:1: not a text file"),
    Case("kitti_eval", "truncated file", "--gt {poses} --est {poses_truncated}", "{poses_truncated}:4: 5 values"),
    Case("kitti_eval", "wrong column count", "--gt {poses_11_columns} --est {poses}", "{poses_11_columns}:2: 11 "),
    Case("kitti_eval", "non-finite value", "--gt {poses} --est {poses_nan}", "{poses_nan}:2: value 12 is 'nan'"),
    Case("kitti_eval", "non-finite value", "--gt {poses_inf} --est {poses}", "{poses_inf}:3: value 4 is 'inf'"),
    Case("kitti_eval", "binary garbage", "--gt {poses} --est {poses} --gt-times {garbage} --est-times {times}",
         "{garbage}:1"),
    Case("kitti_eval", "non-finite value", "--gt {poses} --est {poses} --gt-times {times} --est-times {times_nan}",
         "{times_nan}:2"),
    Case("kitti_eval", "unreadable", "--gt {poses} --est {unreadable}", "{unreadable}: cannot be read",
         file_modes=True),
    Case("kitti_eval", "output under a file", "--gt {poses} --est {poses} --plot {out}/a_file/p.png", "{out}/a_file"),
    Case("kitti_eval", "output in a read-only folder", "--gt {poses} --est {poses} --plot {out}/readonly/p.png",
         "{out}/readonly", file_modes=True),
    Case("kitti_eval", "full disk", "--gt {poses} --est {poses} --plot {out}/p.png", "File too large",
         full_disk=True),
    # kitti_synth
    Case("kitti_synth", "binary garbage", "{out}/w --frames 2 --trajectory {garbage}", "{garbage}:1"),
    Case("kitti_synth", "non-finite value", "{out}/w --trajectory {poses_nan}", "{poses_nan}:2"),
    Case("kitti_synth", "file for a folder", "{out}/a_file --frames 2 --size 96x64", "{out}/a_file"),
    Case("kitti_synth", "output in a read-only folder", "{out}/readonly/w --frames 2 --size 96x64", "{out}/readonly",
         file_modes=True),
    Case("kitti_synth", "full disk", "{out}/w --frames 2 --size 96x64", "{out}/w", full_disk=True),
    # kitti_to_bag: the sequence folder, its files, the bag
    Case("kitti_to_bag", "missing path", "{missing} {out}/bag", "{missing}: sequence folder not found"),
    Case("kitti_to_bag", "file for a folder", "{poses} {out}/bag", "{poses}: sequence folder not found"),
    Case("kitti_to_bag", "truncated file", "{seq_calib_truncated} {out}/bag", "{seq_calib_truncated}/calib.txt:2"),
    Case("kitti_to_bag", "non-finite value", "{seq_calib_nan} {out}/bag", "{seq_calib_nan}/calib.txt:1"),
    Case("kitti_to_bag", "binary garbage", "{seq_calib_binary} {out}/bag", "{seq_calib_binary}/calib.txt:1"),
    Case("kitti_to_bag", "binary garbage", "{seq_times_binary} {out}/bag", "{seq_times_binary}/times.txt:1"),
    Case("kitti_to_bag", "wrong column count", "{seq_times_2_columns} {out}/bag", "{seq_times_2_columns}/times.txt:2"),
    Case("kitti_to_bag", "truncated file", "{seq_times_truncated} {out}/bag", "{seq_times_truncated}/times.txt"),
    Case("kitti_to_bag", "truncated file", "{seq_image_truncated} {out}/bag",
         "{seq_image_truncated}/image_0/000001.png"),
    Case("kitti_to_bag", "binary garbage", "{seq_image_garbage} {out}/bag", "{seq_image_garbage}/image_1/000002.png"),
    Case("kitti_to_bag", "empty file", "{seq_image_empty} {out}/bag", "{seq_image_empty}/image_0/000002.png"),
    Case("kitti_to_bag", "wrong image size", "{seq_image_size} {out}/bag", "{seq_image_size}/image_1/000001.png"),
    Case("kitti_to_bag", "non-finite value", "{seq} {out}/bag --poses {poses_nan}", "{poses_nan}:2"),
    Case("kitti_to_bag", "non-finite value", "{seq_poses_inf} {out}/bag", "poses/00.txt:3"),
    Case("kitti_to_bag", "existing output", "{seq} {out}/existing", "{out}/existing exists; pass --force"),
    Case("kitti_to_bag", "output under a file", "{seq} {out}/a_file/bag", "{out}/a_file"),
    Case("kitti_to_bag", "output in a read-only folder", "{seq} {out}/readonly/bag", "{out}/readonly",
         file_modes=True),
    Case("kitti_to_bag", "full disk", "{seq} {out}/bag", "{out}/bag", full_disk=True),
    # vo_offline: the sequence's files, labels, weights, the trajectory
    Case("vo_offline", "wrong column count", "{seq_labels_columns} --output {out}/t.txt --frontend orb --boxes gt",
         "{seq_labels_columns}/labels/000001.txt:1: 6 values", keeps=TRAJECTORY),
    Case("vo_offline", "non-finite value", "{seq_labels_nan} --output {out}/t.txt --frontend orb --boxes gt",
         "{seq_labels_nan}/labels/000002.txt:1", keeps=TRAJECTORY),
    Case("vo_offline", "binary garbage", "{seq_labels_binary} --output {out}/t.txt --frontend orb --boxes gt",
         "{seq_labels_binary}/labels/000000.txt:1", keeps=TRAJECTORY),
    Case("vo_offline", "wrong image size", "{seq_image_size} --output {out}/t.txt --frontend orb",
         "{seq_image_size}/image_1/000001.png", keeps=TRAJECTORY),
    Case("vo_offline", "binary garbage", "{seq} --output {out}/t.txt --weights {garbage}",
         "{garbage}: not a readable torch checkpoint"),
    Case("vo_offline", "bad value", "{seq} --output {out}/t.txt --weights {weights_bad_inference}",
         "{weights_bad_inference}: its inference settings are unusable"),
    Case("vo_offline", "output under a file", "{seq} --output {out}/a_file/t.txt --frontend orb", "{out}/a_file"),
    Case("vo_offline", "output in a read-only folder", "{seq} --output {out}/readonly/t.txt --frontend orb",
         "{out}/readonly", file_modes=True),
    Case("vo_offline", "full disk", "{seq} --output {out}/t.txt --frontend orb", "{out}/t.txt: File too large",
         full_disk=True, keeps=TRAJECTORY),
    # hpatches_eval
    Case("hpatches_eval", "missing path", "{missing} --frontend orb", "{missing} does not exist"),
    Case("hpatches_eval", "binary garbage", "{hpatches_h_binary} --frontend orb", "H_1_2:1: not a text file"),
    Case("hpatches_eval", "non-finite value", "{hpatches_h_nan} --frontend orb", "H_1_3:2: value 2 is 'nan'"),
    Case("hpatches_eval", "truncated file", "{hpatches_image_truncated} --frontend orb", "4.ppm"),
    Case("hpatches_eval", "binary garbage", "--make-synthetic {out}/h --source-images {garbage}", "{garbage}"),
    Case("hpatches_eval", "file for a folder", "--make-synthetic {out}/a_file --sequences 1", "{out}/a_file"),
    Case("hpatches_eval", "full disk", "--make-synthetic {out}/h --sequences 1 --image-size 64 80", "h",
         full_disk=True),
    # detection_eval: labels are all read before the network loads
    Case("detection_eval", "non-finite value", "{seq_labels_nan}", "{seq_labels_nan}/labels/000002.txt:1"),
    Case("detection_eval", "truncated file", "{seq_labels_truncated}", "{seq_labels_truncated}/labels/000001.txt:2"),
    Case("detection_eval", "binary garbage", "{seq} --weights {garbage}", "{garbage}: not a readable torch checkpoint"),
    Case("detection_eval", "output under a file", "{seq} --json {out}/a_file/d.json", "{out}/a_file"),
    # view_pair_eval: depth PNGs
    Case("view_pair_eval", "wrong image encoding", "{seq_depth_8bit} --frontend orb",
         "{seq_depth_8bit}/depth_0/000000.png: not a 96x64 uint16 depth PNG"),
    Case("view_pair_eval", "wrong image size", "{seq_depth_size} --frontend orb",
         "{seq_depth_size}/depth_1/000000.png: not a 96x64 uint16 depth PNG"),
    Case("view_pair_eval", "missing path", "{missing} --frontend orb", "{missing}: sequence folder not found"),
    # yolopoint_weights: every kind of checkpoint that is not one
    Case("yolopoint_weights", "missing path", "info {missing}", "{missing}: checkpoint not found"),
    Case("yolopoint_weights", "folder for a file", "info {folder}", "{folder}: is a folder"),
    Case("yolopoint_weights", "empty file", "info {empty}", "{empty}: empty file, not a checkpoint"),
    Case("yolopoint_weights", "binary garbage", "info {garbage}", "{garbage}: not a readable torch checkpoint"),
    Case("yolopoint_weights", "binary garbage", "info {poses}", "{poses}: not a readable torch checkpoint"),
    Case("yolopoint_weights", "truncated file", "info {weights_truncated}",
         "{weights_truncated}: not a readable torch checkpoint"),
    Case("yolopoint_weights", "malformed file", "info {weights_code}", "{weights_code}: refused, the file needs "
         "arbitrary unpickling"),
    Case("yolopoint_weights", "malformed file", "info {weights_not_yolopoint}",
         "{weights_not_yolopoint}: no YOLOPoint state_dict"),
    Case("yolopoint_weights", "unreadable", "info {unreadable}", "{unreadable}: cannot be read", file_modes=True),
    Case("yolopoint_weights", "bad value", "info {weights_bad_inference}",
         "{weights_bad_inference}: its inference settings are unusable"),
    Case("yolopoint_weights", "bad value", "strip {weights} {out}/w.pth.tar --yolopoint backend=onnx",
         "--yolopoint backend"),
    Case("yolopoint_weights", "output under a file", "strip {weights} {out}/a_file/w.pth.tar", "{out}/a_file"),
    Case("yolopoint_weights", "full disk", "strip {weights} {out}/w.pth.tar", "{out}/w.pth.tar: cannot be written",
         full_disk=True),
    # yolopoint_train
    Case("yolopoint_train", "binary garbage", "export {garbage} {images} {out}/p",
         "{garbage}: not a readable torch checkpoint"),
    Case("yolopoint_train", "file for a folder", "export {weights} {poses} {out}/p", "{poses}"),
    Case("yolopoint_train", "binary garbage", "joint {out}/run --images {images} --points {points_garbage} --steps 1 "
         "--batch 1", "{points_garbage}/a.npz: not a keypoint file"),
    Case("yolopoint_train", "non-finite value", "joint {out}/run --images {images} --points {points} --labels "
         "{yolo_labels_nan} --steps 1 --batch 1", "{yolo_labels_nan}/a.txt:1"),
    Case("yolopoint_train", "binary garbage", "joint {out}/run --kitti-object {kitti_object_binary} --points "
         "{kitti_object_binary}/points --steps 1 --batch 1", "{kitti_object_binary}/label_2/000000.txt:1"),
    Case("yolopoint_train", "truncated file", "joint {out}/run --coco {coco_truncated} --points {points} --steps 1",
         "{coco_truncated}/annotations/instances_train2017.json:1:"),
    Case("yolopoint_train", "bad value", "joint {out}/run --images {images} --points {points} --steps 1 "
         "--class-balance 2", "--class-balance 2.0: a power in [0, 1]"),
    Case("yolopoint_train", "non-finite value", "joint {out}/run --images {images} --points {points} --steps 1 "
         "--w-obj nan", "--w-obj nan: a finite loss weight"),
    # yolopoint_demo: its first step's refusal is its own
    Case("yolopoint_demo", "file for a folder", "--out {out}/a_file --frames 2 --offline", "{out}/a_file"),
    # vo_node: the params file, the weights, a bad value of each parameter kind (ROS arguments)
    Case("vo_node", "malformed file", "--ros-args --params-file {yaml_malformed}", "{yaml_malformed}:3: not a valid "
         "parameters file"),
    Case("vo_node", "truncated file", "--ros-args --params-file {yaml_truncated}", "{yaml_truncated}"),
    Case("vo_node", "binary garbage", "--ros-args --params-file {garbage}", "{garbage}:1: not a text file"),
    Case("vo_node", "missing path", "--ros-args --params-file {missing}", "{missing}: not found"),
    Case("vo_node", "folder for a file", "--ros-args --params-file {folder}", "{folder}: is a folder"),
    Case("vo_node", "unreadable", "--ros-args --params-file {unreadable}", "{unreadable}: cannot be read",
         file_modes=True),
    Case("vo_node", "missing path", "--ros-args -p weights:={missing}", "{missing}: checkpoint not found"),
    Case("vo_node", "binary garbage", "--ros-args -p weights:={garbage}", "{garbage}: not a readable torch checkpoint"),
    Case("vo_node", "bad value", "--ros-args -p frontend:=orb -p planar:=maybe", "planar"),
    Case("vo_node", "bad value", "--ros-args -p frontend:=orb -p num_features:=0", "num_features"),
    Case("vo_node", "bad value", "--ros-args -p frontend:=orb -p stereo_queue_size:=many", "stereo_queue_size"),
    Case("vo_node", "bad value", "--ros-args -p frontend:=orb -p box_margin_px:=5", "box_margin_px"),
    Case("vo_node", "non-finite value", "--ros-args -p frontend:=orb -p max_depth_m:=.nan", "max_depth_m"),
    Case("vo_node", "bad value", "--ros-args -p frontend:=sift2", "frontend"),
    Case("vo_node", "bad value", "--ros-args -p yolopoint.detection_threshold:=-0.5", "yolopoint.detection_threshold"),
    Case("vo_node", "bad value", "--ros-args -p weights:={weights_bad_inference}", "{weights_bad_inference}: its "
         "inference settings"),
    Case("vo_node", "bad value", "--ros-args -p frontend:=orb -p odom_frame:=\"''\"", "odom_frame"),
    Case("vo_node", "malformed file", "--ros-args -p frontend:=orb -p odom_frame:=", "-p odom_frame:="),
    Case("vo_node", "wrong column count", "--ros-args -p frontend:=orb -p camera_mount_xyz:=[1.0,2.0]",
         "camera_mount_xyz"),
    Case("vo_node", "non-finite value", "--ros-args -p frontend:=orb -p camera_mount_rpy:=[.inf,0.0,0.0]",
         "camera_mount_rpy"),
    Case("vo_node", "bad value", "--ros-args -p frontend:=orb -p dynamic_classes:=5", "dynamic_classes"),
    Case("vo_node", "output under a file", "--ros-args -p frontend:=orb -p trajectory_file:={out}/a_file/t.txt",
         "{out}/a_file"),
    # bag_player, bag_recorder, landmark_map
    Case("bag_player", "missing path", "{missing}", "{missing}: no such bag"),
    Case("bag_player", "binary garbage", "{bag_garbage}", "{bag_garbage}: not a readable rosbag2"),
    Case("bag_player", "empty file", "{empty}", "{empty}: not a readable rosbag2"),
    Case("bag_player", "folder for a file", "{folder}", "{folder}: not a readable rosbag2"),
    Case("bag_player", "truncated file", "{bag_truncated}", "{bag_truncated}: not a readable rosbag2"),
    Case("bag_player", "malformed file", "{bag} --ros-args --params-file {yaml_malformed}", "{yaml_malformed}:3"),
    Case("bag_player", "non-finite value", "{bag} --rate nan", "--rate"),
    Case("bag_recorder", "existing output", "{out}/existing --topics /a", "{out}/existing exists"),
    Case("bag_recorder", "output under a file", "{out}/a_file/bag --topics /a --duration 1", "{out}/a_file"),
    Case("bag_recorder", "non-finite value", "{out}/bag --topics /a --duration nan", "--duration nan"),
    Case("bag_recorder", "binary garbage", "{out}/bag --topics /a --ros-args --params-file {garbage}", "{garbage}:1"),
    Case("landmark_map", "non-finite value", "--out {out}/map --duration nan", "--duration nan"),
    Case("landmark_map", "malformed file", "--out {out}/map --ros-args --params-file {yaml_malformed}",
         "{yaml_malformed}:3"),
    Case("landmark_map", "file for a folder", "--out {out}/a_file --duration 1", "{out}/a_file"),
)


def console_scripts() -> dict[str, str]:
    """name -> 'module:function' of every console script that setup.py declares (read, not run)."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "CONSOLE_SCRIPTS" for t in node.targets):
            entries = ast.literal_eval(node.value)
            return dict((part.strip() for part in entry.split("=", 1)) for entry in entries)
    raise LookupError("setup.py has no CONSOLE_SCRIPTS list")


def cases_by_command() -> dict[str, list[Case]]:
    """Every console script of setup.py with its cases (an empty list: a script without cases)."""
    table: dict[str, list[Case]] = {name: [] for name in console_scripts()}
    for case in CASES:
        table.setdefault(case.command, []).append(case)
    return table


# ------------------------------------------------------------------------------------------ the corpus files

SIZE = (96, 64)  # width, height of the corpus world's images
FRAMES = 4


def _copy_world(world: Path, root: Path, name: str) -> Path:
    """A copy of the good world (sequence 00 and its poses) at root/name; returns its sequence, to break a file of."""
    shutil.copytree(world, root / name)
    return root / name / "sequences" / "00"


def _replace_line(path: Path, line_no: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[line_no - 1] = text
    path.write_text("\n".join(lines) + "\n")


def build_corpus(root: Path) -> dict[str, str]:
    """Write the corpus under `root`; returns the placeholders of CASES and the paths they stand for."""
    rng = np.random.default_rng(19)
    files: dict[str, Path] = {}
    world_root = root / "kitti"
    files["seq"] = write_world(build_world("urban", 0, FRAMES, SIZE), world_root, "00", with_depth=True)
    files["poses"] = world_root / "poses" / "00.txt"
    files["times"] = files["seq"] / "times.txt"
    files["weights"] = BUNDLED_WEIGHTS
    files["missing"] = root / "no_such_file"
    files["folder"] = root / "a_folder"
    files["folder"].mkdir()
    files["empty"] = root / "empty.txt"
    files["empty"].write_bytes(b"")
    files["garbage"] = root / "garbage.bin"
    files["garbage"].write_bytes(b"\xff\xd3" + rng.integers(0, 256, 2046, np.uint8).tobytes())
    files["unreadable"] = root / "unreadable.txt"
    files["unreadable"].write_text("P0: 1\n")
    files["unreadable"].chmod(0o000)

    pose_lines = files["poses"].read_text().splitlines()
    for name, edit in (("poses_truncated", lambda ls: [*ls[:3], " ".join(ls[3].split()[:5])]),
                       ("poses_11_columns", lambda ls: [ls[0], " ".join(ls[1].split()[:11]), *ls[2:]]),
                       ("poses_nan", lambda ls: [ls[0], " ".join([*ls[1].split()[:11], "nan"]), *ls[2:]]),
                       ("poses_inf", lambda ls: [*ls[:2], " ".join([*ls[2].split()[:3], "inf", *ls[2].split()[4:]]),
                                                 *ls[3:]])):
        files[name] = root / f"{name}.txt"
        files[name].write_text("\n".join(edit(pose_lines)) + "\n")
    files["times_nan"] = root / "times_nan.txt"
    files["times_nan"].write_text("0.0\nnan\n0.2\n0.3\n")

    # Sequences with one broken file each.
    good = files["seq"]
    variants = root / "variants"

    def variant(name: str) -> Path:
        files[name] = _copy_world(world_root, variants, name)
        return files[name]

    _replace_line(variant("seq_calib_truncated") / "calib.txt", 2, "P1: 7.1e+02 0.0 4.8")
    _replace_line(variant("seq_calib_nan") / "calib.txt", 1, "P0: " + " ".join(["nan"] + ["1.0"] * 11))
    (variant("seq_calib_binary") / "calib.txt").write_bytes(files["garbage"].read_bytes())
    (variant("seq_times_binary") / "times.txt").write_bytes(files["garbage"].read_bytes())
    _replace_line(variant("seq_times_2_columns") / "times.txt", 2, "0.1 0.2")
    (variant("seq_times_truncated") / "times.txt").write_text("0.0\n0.1\n")
    png = (good / "image_0" / "000001.png").read_bytes()
    (variant("seq_image_truncated") / "image_0" / "000001.png").write_bytes(png[: len(png) // 2])
    (variant("seq_image_garbage") / "image_1" / "000002.png").write_bytes(files["garbage"].read_bytes())
    (variant("seq_image_empty") / "image_0" / "000002.png").write_bytes(b"")
    cv2.imwrite(str(variant("seq_image_size") / "image_1" / "000001.png"), np.zeros((SIZE[1], SIZE[0] + 8), np.uint8))
    variant("seq_poses_inf")
    shutil.copy(files["poses_inf"], variants / "seq_poses_inf" / "poses" / "00.txt")
    (variant("seq_labels_columns") / "labels" / "000001.txt").write_text("Car 1 0 1.0 2.0 3.0\n")
    (variant("seq_labels_nan") / "labels" / "000002.txt").write_text("Car 1 0 1.0 nan 3.0 4.0\n")
    (variant("seq_labels_binary") / "labels" / "000000.txt").write_bytes(files["garbage"].read_bytes())
    (variant("seq_labels_truncated") / "labels" / "000001.txt").write_text("Car 1 0 1.0 2.0 3.0 4.0\nPedestrian 2 1 5")
    cv2.imwrite(str(variant("seq_depth_8bit") / "depth_0" / "000000.png"), np.full(SIZE[::-1], 9, np.uint8))
    cv2.imwrite(str(variant("seq_depth_size") / "depth_1" / "000000.png"), np.ones((8, 8), np.uint16))

    # Weights that are not checkpoints, or not YOLOPoint's.
    import pickle

    import torch

    weights = files["weights"].read_bytes()
    files["weights_truncated"] = root / "truncated.pth.tar"
    files["weights_truncated"].write_bytes(weights[: len(weights) // 2])
    files["weights_code"] = root / "runs_code.pth.tar"
    files["weights_code"].write_bytes(pickle.dumps({"model_state_dict": _RunsCode()}))
    files["weights_not_yolopoint"] = root / "not_yolopoint.pth.tar"
    torch.save({"epoch": 3}, files["weights_not_yolopoint"])
    files["weights_bad_inference"] = root / "bad_inference.pth.tar"  # an NMS radius must be a whole number of px
    torch.save({**torch.load(files["weights"], weights_only=True), "inference": {"nms_radius": 4.5}},
               files["weights_bad_inference"])

    # ROS parameter files.
    files["yaml_malformed"] = root / "malformed.yaml"
    files["yaml_malformed"].write_text("yolopoint_vo:\n  ros__parameters:\n    mode: [stereo, mono\n    planar: true\n")
    vo_yaml = (REPO / "config" / "vo.yaml").read_text()
    files["yaml_truncated"] = root / "truncated.yaml"
    files["yaml_truncated"].write_text(vo_yaml[: vo_yaml.index("ros__parameters:") + len("ros__param")])

    # Bags.
    files["bag"] = root / "bag"
    convert(KittiSequence(good), files["bag"], [0, 1], None, "mcap", 0.0, False)
    mcap = next(files["bag"].glob("*.mcap")).read_bytes()
    files["bag_truncated"] = root / "truncated.mcap"
    files["bag_truncated"].write_bytes(mcap[:300])
    files["bag_garbage"] = root / "garbage.mcap"
    files["bag_garbage"].write_bytes(files["garbage"].read_bytes())

    # HPatches folders with one broken file each.
    for name, broken, data in (("hpatches_h_binary", "H_1_2", files["garbage"].read_bytes()),
                               ("hpatches_h_nan", "H_1_3", b"1 0 0\n0 nan 0\n0 0 1\n"),
                               ("hpatches_image_truncated", "4.ppm", None)):
        files[name] = root / name
        [sequence] = make_hpatches_like(files[name], 1, image_hw=(64, 80))
        target = sequence / broken
        target.write_bytes(data if data is not None else target.read_bytes()[:100])

    # Training inputs: one image, its keypoints, YOLO labels.
    files["images"] = root / "images"
    files["images"].mkdir()
    cv2.imwrite(str(files["images"] / "a.png"), cv2.imread(str(good / "image_2" / "000000.png")))
    files["points"] = root / "points"
    files["points"].mkdir()
    np.savez(files["points"] / "a.npz", points=np.array([[10.0, 10.0], [20.0, 30.0]], np.float32))
    files["points_garbage"] = root / "points_garbage"
    files["points_garbage"].mkdir()
    shutil.copy(files["garbage"], files["points_garbage"] / "a.npz")
    files["yolo_labels_nan"] = root / "yolo_labels_nan"
    files["yolo_labels_nan"].mkdir()
    (files["yolo_labels_nan"] / "a.txt").write_text("0 0.5 nan 0.2 0.2\n")
    # Object-detection datasets in their own layouts: a KITTI object split, a COCO root.
    files["kitti_object_binary"] = root / "kitti_object"
    for folder in ("image_2", "label_2", "points"):
        (files["kitti_object_binary"] / folder).mkdir(parents=True)
    shutil.copy(files["images"] / "a.png", files["kitti_object_binary"] / "image_2" / "000000.png")
    shutil.copy(files["points"] / "a.npz", files["kitti_object_binary"] / "points" / "000000.npz")
    shutil.copy(files["garbage"], files["kitti_object_binary"] / "label_2" / "000000.txt")
    files["coco_truncated"] = root / "coco"
    (files["coco_truncated"] / "annotations").mkdir(parents=True)
    (files["coco_truncated"] / "annotations" / "instances_train2017.json").write_text('{"images": [{"id": 1, "fil')
    return {name: str(path) for name, path in files.items()}


class _RunsCode:
    """Unpickling this would call os.getcwd: a stand-in for a payload that runs code (never unpickled here)."""

    def __reduce__(self):
        import os

        return os.getcwd, ()


def main() -> int:
    for command, cases in cases_by_command().items():
        kinds = sorted({case.kind for case in cases})
        print(f"{command} ({len(cases)} cases): {', '.join(kinds) or 'NONE'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
