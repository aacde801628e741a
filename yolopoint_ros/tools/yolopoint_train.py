"""`yolopoint_train`: train YOLOPoint as the paper does: `shapes` (MagicPoint), `export` (homographic
adaptation) and `joint` (keypoints, descriptors and objects on image pairs).

  yolopoint_train shapes runs/magicpoint --steps 20000
  yolopoint_train export runs/magicpoint/best.pth.tar IMAGES_DIR runs/points
  yolopoint_train joint runs/joint --images IMAGES_DIR --points runs/points --labels LABELS_DIR
  yolopoint_train joint runs/synth --kitti world/sequences/20 world/sequences/21 --points runs/p20 runs/p21 \\
      --stereo 0.25 --temporal 0.25
  yolopoint_train joint runs/kitti --kitti data/sequences/00 --points runs/points --init YOLOPointN.pth.tar \\
      --freeze-backbone 20 --lr 1e-4
  yolopoint_train joint runs/coco --coco coco --points runs/coco_points          (coco/train2017, annotations/)
  yolopoint_train joint runs/kitti --kitti-object data_object/training --points runs/kitti_points --init ...
  torchrun --nproc-per-node 4 $(which yolopoint_train) joint runs/joint ... --batch 64   (DDP: 4 processes)
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
from pathlib import Path

import torch

from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.cli import report_error
from yolopoint_ros.errors import CheckpointError, ConfigError, YolopointError
from yolopoint_ros.model import VARIANTS, YOLOPoint, build_model, load_checkpoint
from yolopoint_ros.model.optimize import fuse_batchnorm
from yolopoint_ros.train.datasets import (
    CocoSource,
    FolderSource,
    KittiObjectSource,
    KittiSource,
    LabelledImages,
    PairDataset,
    class_counts,
)
from yolopoint_ros.train.distributed import (
    Processes,
    error_line,
    from_environment,
    lost_peer,
    process_device,
    stop,
)
from yolopoint_ros.train.export import ExportConfig, export_folder
from yolopoint_ros.train.losses import DescriptorLossConfig, class_balance_weights
from yolopoint_ros.train.shapes import ShapesDataset
from yolopoint_ros.train.trainer import JointTask, ShapesTask, TrainConfig, Trainer

DETECT_PREFIX = "model.Detect."


def image_size(text: str) -> tuple[int, int]:
    """'HxW' with both sides positive multiples of 32."""
    try:
        height, width = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--img-size {text!r}: write HxW, e.g. 256x320") from None
    if height <= 0 or width <= 0 or height % 32 or width % 32:
        raise argparse.ArgumentTypeError(f"--img-size {text}: both sides must be positive multiples of 32")
    return height, width


def _common(parser: argparse.ArgumentParser, lr_help: str) -> None:
    parser.add_argument("out", type=Path, help="run folder (checkpoints, log.csv, loss_curves.png)")
    parser.add_argument("--variant", choices=list(VARIANTS), default="n", help="network size (default n)")
    parser.add_argument("--img-size", type=image_size, default=(256, 320), help="HxW, multiples of 32 (256x320)")
    parser.add_argument("--batch", type=int, default=8,
                        help="images per optimisation step over all processes (the global batch; default 8)")
    parser.add_argument("--steps", type=int, default=1000, help="total optimisation steps (default 1000)")
    parser.add_argument("--lr", type=float, help=lr_help)
    parser.add_argument("--warmup-steps", type=int, default=0, metavar="N",
                        help="the learning rate rises linearly from --lr/N to --lr over the run's first N steps "
                             "(recorded in the checkpoints; --resume goes on with it; default 0: none)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda or cuda:N (default auto)")
    parser.add_argument("--workers", type=int, default=0, help="data loader processes (default 0)")
    parser.add_argument("--checkpoint-every", type=int, default=500, help="steps between checkpoints (500)")
    parser.add_argument("--log-every", type=int, default=10, help="steps between progress lines off a terminal")
    parser.add_argument("--resume", action="store_true",
                        help="continue from OUT/last.pth.tar (with a lower --lr: a learning-rate step)")
    _distributed(parser)


def _distributed(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("several processes (torchrun), accumulation, mixed precision")
    group.add_argument("--micro-batch", type=int,
                       help="images per forward pass of one process (default --batch / processes); --batch stays "
                            "the global batch, reached by accumulating --batch / (processes x micro-batch) passes")
    group.add_argument("--sync-bn", action="store_true",
                       help="BatchNorm statistics over every process's micro-batch (SyncBatchNorm; CUDA only)")
    group.add_argument("--amp", action="store_true", help="float16 mixed precision with a gradient scaler (CUDA)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="yolopoint_train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    shapes = sub.add_parser("shapes", help="train the keypoint detector on synthetic shapes (MagicPoint)")
    _common(shapes, "Adam learning rate (default 1e-3)")

    export = sub.add_parser("export", help="homographic adaptation: pseudo ground-truth keypoints per image")
    export.add_argument("checkpoint", type=Path, help="detector checkpoint, e.g. a shapes run's best.pth.tar")
    export.add_argument("images", type=Path, help="folder of images")
    export.add_argument("out", type=Path, help="folder for one <stem>.npz per image (points K×2, scores)")
    export.add_argument("--num-homographies", type=int, default=100, help="warps per image, identity included")
    export.add_argument("--threshold", type=float, default=0.015, help="heatmap detection threshold (0.015)")
    export.add_argument("--nms", type=int, default=4, help="NMS radius in pixels (4)")
    export.add_argument("--batch", type=int, default=16, help="warped images per network pass (16)")
    export.add_argument("--seed", type=int, default=0)
    export.add_argument("--device", default="auto")

    joint = sub.add_parser("joint", help="keypoints + descriptors + objects on homography, stereo and temporal pairs")
    _common(joint, "Adam learning rate (default 1e-3, or 1e-4 with --init)")
    source = joint.add_mutually_exclusive_group(required=True)
    source.add_argument("--images", type=Path, help="folder of training images")
    source.add_argument("--kitti", type=Path, nargs="+",
                        help="KITTI-layout sequence folders with labels/ (kitti_synth), one --points folder each")
    source.add_argument("--coco", type=Path, metavar="ROOT",
                        help="COCO 2017: ROOT/<split>/ images, ROOT/annotations/instances_<split>.json boxes and "
                             "class list (crowd regions ignored)")
    source.add_argument("--kitti-object", type=Path, metavar="TRAINING",
                        help="KITTI object detection 'training' folder: image_2/ and label_2/ (the 7 classes; "
                             "DontCare and Person_sitting ignored regions)")
    joint.add_argument("--split", default="train2017", help="the --coco split (default train2017)")
    joint.add_argument("--points", type=Path, nargs="+", required=True,
                       help="keypoint labels written by `export`: one folder, or one per --kitti sequence")
    joint.add_argument("--labels", type=Path, help="YOLO label folder (<stem>.txt: class cx cy w h, normalised)")
    joint.add_argument("--names", help=f"comma-separated class names of --images labels (default the KITTI "
                                       f"{len(KITTI_CLASSES)})")
    joint.add_argument("--init", type=Path, help="start from this checkpoint; its Detect layer is replaced when "
                                                 "the class count differs")
    joint.add_argument("--freeze-backbone", type=int, default=0, metavar="EPOCHS",
                       help="train only the Detect layer for this many epochs, then everything (default 0)")
    joint.add_argument("--w-desc", type=float, default=1.0, help="descriptor loss weight (1.0)")
    joint.add_argument("--w-obj", type=float, default=1.0, help="object loss weight (1.0)")
    joint.add_argument("--class-balance", type=float, default=0.0, metavar="POWER",
                       help="weight each box's classification loss by (1 / boxes of its class in the training "
                            "labels)^POWER, mean 1 over the boxes: 0.5 square-root inverse frequency, 1 inverse "
                            "frequency (default 0: unweighted); counts and weights go into every checkpoint")
    joint.add_argument("--mosaic", type=float, default=0.5, help="probability of a 4-image mosaic (0.5)")
    joint.add_argument("--stereo", type=float, default=0.0,
                       help="fraction of pairs that are a frame's left and right views (--kitti with depth: "
                            "kitti_synth --depth); correspondences from depth (default 0)")
    joint.add_argument("--temporal", type=float, default=0.0,
                       help="fraction of pairs that are one camera a few frames apart; correspondences from depth "
                            "and the poses, moving objects masked (default 0)")
    joint.add_argument("--max-gap", type=int, default=2, help="frames between the views of a temporal pair (2)")
    joint.add_argument("--positive-margin", type=float, default=1.0, help="m_p of the descriptor hinge (1.0)")
    joint.add_argument("--negative-margin", type=float, default=0.2, help="m_n of the descriptor hinge (0.2)")
    return parser


def init_model(path: Path, names: list[str]) -> YOLOPoint:
    """A checkpoint's network with a fresh Detect layer when its class count differs from `names`."""
    loaded, info = load_checkpoint(path)
    if info.num_classes == len(names):
        return loaded
    model = build_model(info.variant, len(names))
    kept = {k: v for k, v in loaded.state_dict().items() if not k.startswith(DETECT_PREFIX)}
    missing, unexpected = model.load_state_dict(kept, strict=False)
    if unexpected or any(not k.startswith(DETECT_PREFIX) for k in missing):
        raise CheckpointError(f"{path}: only the Detect layer may differ, but {missing + unexpected} do")
    print(f"yolopoint_train: {path.name}: Detect layer replaced ({info.num_classes} -> {len(names)} classes)",
          file=sys.stderr)
    return model


def _train_config(args: argparse.Namespace, lr: float, freeze_steps: int = 0, record: dict | None = None,
                  ) -> TrainConfig:
    return TrainConfig(out_dir=args.out, steps=args.steps, batch=args.batch, lr=lr, seed=args.seed,
                       device=args.device, checkpoint_every=args.checkpoint_every, workers=args.workers,
                       freeze_steps=freeze_steps, warmup_steps=args.warmup_steps, log_every=args.log_every,
                       micro_batch=args.micro_batch, sync_bn=args.sync_bn, amp=args.amp,
                       args={k: str(v) for k, v in vars(args).items()},
                       record=record or {})


def _lr(args: argparse.Namespace, default: float) -> float:
    """--lr, or the command's default when it is left out (an explicit 0 stays 0)."""
    return default if args.lr is None else args.lr


def class_balance(source: LabelledImages | KittiSource, names: list[str], power: float) -> dict:
    """The checkpoint's record of --class-balance: the power, boxes per class and the weights they give."""
    if not 0.0 <= power <= 1.0:
        raise ConfigError(f"--class-balance {power}: a power in [0, 1] (0.5: square-root inverse frequency)")
    counts = class_counts(source, len(names))
    if counts.sum() == 0:
        raise ConfigError("--class-balance: the training labels hold no boxes to count; leave it out")
    weights = class_balance_weights(counts, power)
    return {"power": power, "counts": dict(zip(names, counts.tolist(), strict=True)),
            "weights": dict(zip(names, weights.tolist(), strict=True))}


def run_shapes(args: argparse.Namespace, processes: Processes) -> Trainer:
    names = list(KITTI_CLASSES)
    dataset = ShapesDataset(*args.img_size, seed=args.seed)
    task = ShapesTask()
    return Trainer(build_model(args.variant, len(names)), names, task, task.loss_names, dataset,
                   _train_config(args, _lr(args, 1e-3)), processes)


def joint_source(args: argparse.Namespace) -> tuple[LabelledImages | KittiSource, list[str]]:
    """The training images of `joint` and their class names."""
    names = [n.strip() for n in args.names.split(",")] if args.names else list(KITTI_CLASSES)
    if args.names and args.images is None and (args.coco is not None or names != list(KITTI_CLASSES)):
        raise ConfigError("--names: the class list comes with --kitti, --kitti-object and --coco; leave it out")
    if args.kitti is not None:
        return KittiSource(args.kitti, args.points), names
    if len(args.points) != 1:
        raise ConfigError("--points: --images, --coco and --kitti-object take one keypoint folder")
    if args.coco is not None:
        source = CocoSource(args.coco, args.split, args.points[0])
        return source, list(source.names)
    if args.kitti_object is not None:
        return KittiObjectSource(args.kitti_object, args.points[0]), names
    return FolderSource(args.images, args.points[0], args.labels, len(names)), names


def run_joint(args: argparse.Namespace, processes: Processes) -> Trainer:
    source, names = joint_source(args)
    if not 0.0 <= args.mosaic <= 1.0:
        raise ConfigError(f"--mosaic {args.mosaic}: a probability in [0, 1]")
    if args.max_gap < 1:
        raise ConfigError(f"--max-gap {args.max_gap}: at least 1 frame")
    dataset = PairDataset(source, args.img_size, seed=args.seed, mosaic_prob=args.mosaic, stereo_prob=args.stereo,
                          temporal_prob=args.temporal, max_gap=args.max_gap)
    balance = class_balance(source, names, args.class_balance) if args.class_balance else None
    model = init_model(args.init, names) if args.init else build_model(args.variant, len(names))
    task = JointTask(args.w_desc, args.w_obj, DescriptorLossConfig(positive_margin=args.positive_margin,
                                                                   negative_margin=args.negative_margin),
                     tuple(balance["weights"].values()) if balance else None)
    steps_per_epoch = math.ceil(len(source) / args.batch)
    lr = _lr(args, 1e-4 if args.init else 1e-3)
    return Trainer(model, names, task, task.loss_names, dataset,
                   _train_config(args, lr, args.freeze_backbone * steps_per_epoch,
                                 {"class_balance": balance} if balance else None), processes)


def run_export(args: argparse.Namespace, processes: Processes) -> int:
    device = process_device(args.device, processes)
    model, _ = load_checkpoint(args.checkpoint, device)
    model = fuse_batchnorm(model)  # inference only: the same outputs, faster
    config = ExportConfig(num_homographies=args.num_homographies, detection_threshold=args.threshold,
                          nms_radius=args.nms, batch=args.batch)

    def report(i: int, n: int, path: Path, keypoints: int) -> None:
        print(f"[{i + 1}/{n}] {path.name}: {keypoints} keypoints", file=sys.stderr)

    return export_folder(model, args.images, args.out, config, seed=args.seed, device=device, on_image=report,
                         processes=processes)


def _remove_unfinished_run(out: Path) -> None:
    """A new run folder that failed before its first checkpoint holds nothing worth keeping: it goes again."""
    if not any(out.glob("*.pth.tar")):
        shutil.rmtree(out, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    torch.manual_seed(args.seed)  # before the model is built: the initial weights follow --seed
    where, processes = "yolopoint_train", None
    new_run = not args.out.exists()
    try:
        processes = from_environment()
        if processes.distributed:
            where = f"yolopoint_train: rank {processes.rank}/{processes.world_size}"
        if args.command == "export":
            count = run_export(args, processes)
            if processes.is_main:
                print(f"yolopoint_train: pseudo ground truth of {count} images in {args.out}")
            return 0
        trainer = run_shapes(args, processes) if args.command == "shapes" else run_joint(args, processes)
        if args.resume:
            trainer.resume()
        last = trainer.run()
        stop()
        if processes.is_main:
            print(f"yolopoint_train: step {trainer.step}, loss {last.get('total', float('nan')):.4f}; "
                  f"checkpoints in {args.out}")
    except (YolopointError, OSError) as exc:
        if new_run and args.command != "export" and (processes is None or processes.is_main):
            _remove_unfinished_run(args.out)
        return report_error(where, exc)
    except RuntimeError as exc:
        if not lost_peer(exc):
            raise
        print(f"{where}: another process of the run is gone ({error_line(exc)}); the torchrun report of the machine "
              "it ran on names its rank. Resume from the last checkpoint with --resume", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
