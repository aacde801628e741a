"""The training loop: tasks (shapes, joint), Adam with a linear warm-up, freezing, checkpoints (official layout), CSV
log, PNG curves, resume.

A run lives in one folder: `last.pth.tar`, `best.pth.tar`, `checkpoints/step_NNNNNNN.pth.tar`, `log.csv` and
`loss_curves.png`. Samples are drawn by global position, so `--resume` continues the same sample stream, and under
torchrun every process trains a DistributedDataParallel copy on its slice of each step; rank 0 writes the folder.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch

from yolopoint_ros.data.atomic import atomic_path, remove_stale_partials
from yolopoint_ros.errors import CheckpointError, ConfigError
from yolopoint_ros.features.yolopoint_config import PACKAGE_SETTINGS
from yolopoint_ros.model import YOLOPoint, save_checkpoint
from yolopoint_ros.progress import ProgressBar
from yolopoint_ros.train.datasets import collate
from yolopoint_ros.train.distributed import (
    SINGLE_PROCESS,
    Processes,
    all_sum,
    from_main,
    gather,
    process_device,
    rank_seed,
    start,
)
from yolopoint_ros.train.losses import (
    DEFAULT_DESCRIPTOR_LOSS,
    DescriptorLossConfig,
    descriptor_loss,
    detector_loss,
    object_loss,
    valid_cells,
)

# Modules trained by `joint` while the rest is frozen (new-class fine-tuning): the object head only.
HEAD_MODULES = ("Detect",)


# ------------------------------------------------------------------------------------------------ tasks


@dataclass(frozen=True)
class StepShare:
    """What one micro-batch is of its optimisation step, so that the step's loss does not depend on how the
    global batch was split over processes and micro-batches.

    The detector losses are means over the valid 8×8 cells of the whole step: `num_valid_cells` holds that count per
    valid-mask name, summed over every micro-batch of every process. The other losses (descriptor hinge, YOLO
    box/obj/cls: their counts come from sampling and anchor assignment inside the loss) are means of the
    micro-batches' means: they are divided by `micro_batches`, the micro-batches of the step over all processes.
    With one process and no accumulation this is exactly the plain loss of the batch.
    """

    micro_batches: int = 1
    num_valid_cells: dict[str, torch.Tensor] = field(default_factory=dict)


WHOLE_BATCH = StepShare()


def network_of(model: torch.nn.Module) -> YOLOPoint:
    """The YOLOPoint inside a DistributedDataParallel wrapper (which holds it as .module), or the model itself."""
    return getattr(model, "module", model)


class ShapesTask:
    """MagicPoint: the detector loss only (keypoint head and shared backbone learn)."""

    loss_names = ("det",)
    valid_masks = ("valid_mask",)

    def __call__(self, model: torch.nn.Module, batch: dict[str, torch.Tensor],
                 share: StepShare = WHOLE_BATCH) -> dict[str, torch.Tensor]:
        out = model(batch["image"])
        det = detector_loss(out["semi"], batch["keypoint_map"], batch["valid_mask"],
                            share.num_valid_cells.get("valid_mask"))
        return {"total": det, "det": det}


@dataclass
class JointTask:
    """L = L_det + L_det,warp + w_desc·(L_corr + L_ncorr) + w_obj·L_obj, the pair in one forward pass;
    class_weights: one per class for L_obj's classification term (losses.class_balance_weights), or None."""

    desc_weight: float = 1.0
    obj_weight: float = 1.0
    descriptor: DescriptorLossConfig = DEFAULT_DESCRIPTOR_LOSS
    class_weights: tuple[float, ...] | None = None
    loss_names: tuple[str, ...] = field(default=("det", "det_warp", "desc_corr", "desc_ncorr", "box", "obj", "cls"),
                                        init=False)
    valid_masks: tuple[str, ...] = field(default=("valid_mask", "warped_valid_mask"), init=False)
    class_weight_tensor: torch.Tensor | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for flag, weight in (("--w-desc", self.desc_weight), ("--w-obj", self.obj_weight)):
            if not (math.isfinite(weight) and weight >= 0.0):
                raise ConfigError(f"{flag} {weight}: a finite loss weight, 0 or more (0 leaves that loss out)")
        m_p, m_n = self.descriptor.positive_margin, self.descriptor.negative_margin
        if not (math.isfinite(m_p) and math.isfinite(m_n) and -1.0 <= m_n < m_p <= 1.0):
            raise ConfigError(f"--positive-margin {m_p} and --negative-margin {m_n}: margins on the dot product of "
                              "unit descriptors, -1 <= m_n < m_p <= 1 (SuperPoint: 1 and 0.2)")
        if self.class_weights is not None:  # built once, moved to the model's device at the first step
            self.class_weight_tensor = torch.tensor(self.class_weights)

    def __call__(self, model: torch.nn.Module, batch: dict[str, torch.Tensor],
                 share: StepShare = WHOLE_BATCH) -> dict[str, torch.Tensor]:
        images = batch["image"]
        out = model(torch.cat((images, batch["warped"])))
        semi, semi_warped = out["semi"].chunk(2)
        desc, desc_warped = out["desc"].float().chunk(2)  # under --amp: sample at float32 pixel coordinates
        det = detector_loss(semi, batch["keypoint_map"], batch["valid_mask"], share.num_valid_cells.get("valid_mask"))
        det_warp = detector_loss(semi_warped, batch["warped_keypoint_map"], batch["warped_valid_mask"],
                                 share.num_valid_cells.get("warped_valid_mask"))
        corr, ncorr = descriptor_loss(desc, desc_warped, batch["correspondence"], batch["correspondence_valid"],
                                      self.descriptor)
        detect = network_of(model).model.Detect
        if self.class_weight_tensor is not None:
            self.class_weight_tensor = self.class_weight_tensor.to(images.device)
        obj, parts = object_loss([m[:len(images)] for m in out["objects"]], batch["targets"], detect.anchors,
                                 detect.stride, tuple(images.shape[2:]), class_weights=self.class_weight_tensor)
        corr, ncorr, obj = (v / share.micro_batches for v in (corr, ncorr, obj))
        parts = {k: v / share.micro_batches for k, v in parts.items()}
        total = det + det_warp + self.desc_weight * (corr + ncorr) + self.obj_weight * obj
        return {"total": total, "det": det, "det_warp": det_warp, "desc_corr": corr, "desc_ncorr": ncorr, **parts}


Task = Callable[[torch.nn.Module, dict[str, torch.Tensor], StepShare], dict[str, torch.Tensor]]


# ---------------------------------------------------------------------------------------------- trainer


@dataclass(frozen=True)
class TrainConfig:
    """One run. batch: images per optimisation step over all processes; micro_batch: images per forward pass of
    one process (None = batch / processes); freeze_steps: steps at the start during which only HEAD_MODULES
    learn (0 = none); warmup_steps: the run's first steps, over which the learning rate rises linearly to lr
    (warmup_lr; 0 = none); sync_bn: BatchNorm statistics over every process's micro-batch (CUDA only); amp: float16
    autocast with a gradient scaler (CUDA only)."""

    out_dir: Path
    steps: int
    batch: int = 8
    lr: float = 1e-3
    seed: int = 0
    device: str = "auto"
    checkpoint_every: int = 500
    workers: int = 0
    freeze_steps: int = 0
    warmup_steps: int = 0
    log_every: int = 10
    micro_batch: int | None = None
    sync_bn: bool = False
    amp: bool = False
    args: dict = field(default_factory=dict)  # the command line, stored in every checkpoint
    record: dict = field(default_factory=dict)  # more entries of every checkpoint (e.g. "class_balance")


def warmup_lr(lr: float, step: int, warmup_steps: int) -> float:
    """The learning rate of the run's step `step` (1-based, as in log.csv): lr·step/warmup_steps during the warm-up,
    then lr. A fine-tune's fresh Adam takes its first, largest steps at a small rate (YOLOv5 warms up likewise)."""
    return lr * min(1.0, step / warmup_steps) if warmup_steps > 0 else lr


class StepSampler(torch.utils.data.Sampler):
    """The global draw positions one process takes, micro-batch after micro-batch, for steps first..last-1.

    Step s draws positions s·batch .. (s+1)·batch − 1 whatever the number of processes; process r takes the r-th
    equal slice of them, cut into micro-batches. So the step sees the same items as a single process would.
    """

    def __init__(self, first_step: int, last_step: int, batch: int, processes: Processes):
        self.first, self.last, self.batch, self.processes = first_step, last_step, batch, processes
        self.share = batch // processes.world_size

    def __len__(self) -> int:
        return (self.last - self.first) * self.share

    def __iter__(self):
        for step in range(self.first, self.last):
            start = step * self.batch + self.processes.rank * self.share
            yield from range(start, start + self.share)


class Trainer:
    """Runs `task` on batches of `dataset` (items by global position) and keeps the run folder up to date.

    Under torchrun each process trains a DistributedDataParallel copy on its slice of every step (StepSampler),
    accumulating `batch / (processes · micro_batch)` micro-batches per step; rank 0 alone writes the run folder.
    """

    def __init__(self, model: YOLOPoint, names: Sequence[str], task: Task, loss_names: Sequence[str],
                 dataset: torch.utils.data.Dataset, config: TrainConfig, processes: Processes = SINGLE_PROCESS):
        if config.steps < 1 or config.batch < 1 or config.checkpoint_every < 1:
            raise ConfigError("--steps, --batch and --checkpoint-every must be positive integers")
        if config.warmup_steps < 0:
            raise ConfigError(f"--warmup-steps {config.warmup_steps}: a number of steps, 0 or more (0: no warm-up)")
        if not math.isfinite(config.lr) or config.lr < 0:
            raise ConfigError(f"--lr {config.lr}: a finite learning rate, 0 or more (e.g. 1e-4)")
        self.processes = processes
        self.accumulation = self._accumulation(config, processes)
        self.device = process_device(config.device, processes)
        if (config.amp or config.sync_bn) and self.device.type != "cuda":
            raise ConfigError(f"--amp and --sync-bn need CUDA, but the device is {self.device}: leave them out on CPU")
        self.model = model.to(self.device)
        self.names, self.task, self.dataset, self.config = list(names), task, dataset, config
        self.columns = ["step", "total", *loss_names, "lr", "seconds"]
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.lr)
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=config.amp)
        self.step = 0
        self.elapsed_s = 0.0
        self.best_loss = float("inf")
        self.history: list[dict[str, float]] = []
        torch.manual_seed(rank_seed(config.seed, processes.rank))
        self.out = Path(config.out_dir)
        self.forward_model: torch.nn.Module = self.model
        if processes.distributed:
            start(processes, self.device)
            if config.sync_bn:
                self.model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(self.model)
            # Unused parameters: `shapes` leaves the descriptor and object heads out, a frozen backbone gets no
            # gradient. DDP starts from rank 0's weights and keeps rank 0's BatchNorm buffers.
            self.forward_model = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=True)

    @staticmethod
    def _accumulation(config: TrainConfig, processes: Processes) -> int:
        ranks = processes.world_size
        if config.batch % ranks:
            raise ConfigError(f"--batch {config.batch} is the global batch: it must be a multiple of the "
                              f"{ranks} processes")
        micro = config.batch // ranks if config.micro_batch is None else config.micro_batch
        if micro < 1 or (config.batch // ranks) % micro:
            raise ConfigError(f"--micro-batch {micro} must divide the {config.batch // ranks} images of each of the "
                              f"{ranks} processes per step")
        return config.batch // ranks // micro

    # ------------------------------------------------------------------------------------ resume

    def resume(self, path: str | os.PathLike | None = None) -> None:
        """Continue from a checkpoint this trainer wrote (default: the run folder's last.pth.tar) on every process.

        Rank 0 reads the file and hands it to the others, so the run folder need not be shared between machines.
        The learning rate is this trainer's config.lr, not the checkpoint's: resuming with a lower --lr is how a run
        steps its learning rate down. The warm-up belongs to the run: the checkpoint's warmup_steps must be this
        trainer's, and the schedule goes on from the checkpoint's step.
        """
        path = Path(path) if path is not None else self.out / "last.pth.tar"
        payload: object = None
        if self.processes.is_main:
            try:
                payload = torch.load(path, map_location="cpu", weights_only=True) if path.is_file() else \
                    f"{path}: nothing to resume; start without --resume or pass the right output folder"
            except (RuntimeError, EOFError, ValueError, OSError) as exc:
                payload = f"{path}: cannot be read ({exc!r}); resume from an earlier checkpoint of the run"
        payload = from_main(payload)
        if isinstance(payload, str):
            raise CheckpointError(payload)
        try:
            network_of(self.model).load_state_dict(payload["model_state_dict"])
            self.optimizer.load_state_dict(payload["optimizer_state_dict"])
            self.step = int(payload["global_step"])
            self._restore_rng(payload)
            if "grad_scaler_state" in payload:
                self.scaler.load_state_dict(payload["grad_scaler_state"])
        except (RuntimeError, KeyError, ValueError, TypeError, EOFError) as exc:
            raise CheckpointError(
                f"{path}: cannot resume from it ({exc!r}); it must be a checkpoint written by a run of the same "
                "sub-command, variant and class list (to start from official weights use --init)") from exc
        warmup = int(payload.get("warmup_steps", 0))
        if warmup != self.config.warmup_steps:
            raise ConfigError(f"--warmup-steps {self.config.warmup_steps}: {path} was trained with --warmup-steps "
                              f"{warmup} (the run's first steps); resume with --warmup-steps {warmup}")
        self.elapsed_s = float(payload.get("elapsed_s", 0.0))
        self.best_loss = float(payload.get("best_loss", float("inf")))
        self.history = [row for row in self._read_log() if row["step"] <= self.step] if self.processes.is_main else []

    def _rng_state(self) -> dict[str, torch.Tensor]:
        state = {"cpu": torch.get_rng_state()}
        if self.device.type == "cuda":
            state["cuda"] = torch.cuda.get_rng_state(self.device)
        return state

    def _restore_rng(self, payload: dict) -> None:
        """Every process's generator as it was; a run resumed on more processes than it was saved from reseeds the
        ranks that have no saved state from (seed + step, rank)."""
        states = payload.get("rank_rng_states") or [{"cpu": payload["torch_rng_state"]}]
        rank = self.processes.rank
        if rank < len(states):
            torch.set_rng_state(states[rank]["cpu"])
            if "cuda" in states[rank] and self.device.type == "cuda":
                torch.cuda.set_rng_state(states[rank]["cuda"], self.device)
        else:
            torch.manual_seed(rank_seed(self.config.seed + self.step, rank))

    def _read_log(self) -> list[dict[str, float]]:
        log = self.out / "log.csv"
        if not log.is_file():
            return []
        with log.open() as f:
            return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]

    # -------------------------------------------------------------------------------------- loop

    def _set_frozen(self, frozen: bool) -> None:
        for name, module in network_of(self.model).model.named_children():
            if name in HEAD_MODULES:
                continue
            module.requires_grad_(not frozen)
            if frozen:
                module.eval()  # frozen BatchNorm keeps its statistics too

    def run(self) -> dict[str, float]:
        """Train up to config.steps; returns the last step's losses (over every process)."""
        cfg = self.config
        main = self.processes.is_main
        if main:
            self.out.mkdir(parents=True, exist_ok=True)
            for folder in (self.out, self.out / "checkpoints"):
                remove_stale_partials(folder)  # what a killed run was writing (its last complete files stay)
            self._write_log()  # drops rows past a resumed checkpoint
        loader = torch.utils.data.DataLoader(
            self.dataset, batch_size=cfg.batch // self.processes.world_size // self.accumulation,
            sampler=StepSampler(self.step, cfg.steps, cfg.batch, self.processes), num_workers=cfg.workers,
            collate_fn=collate, drop_last=True)
        progress = ProgressBar(cfg.steps, "train", "steps", every=cfg.log_every, enabled=main)
        started = time.perf_counter() - self.elapsed_s
        window: list[float] = []
        last: dict[str, float] = {}
        micro_batches = iter(loader)
        with contextlib.ExitStack() as stack:
            writer = None
            if main:
                log_file = stack.enter_context((self.out / "log.csv").open("a", newline=""))
                writer = csv.DictWriter(log_file, fieldnames=self.columns)
            while self.step < cfg.steps:
                frozen = self.step < cfg.freeze_steps
                losses = self._train_step([next(micro_batches) for _ in range(self.accumulation)], frozen)
                self.step += 1
                self.elapsed_s = time.perf_counter() - started
                last = {"step": self.step, **losses, "lr": self.optimizer.param_groups[0]["lr"],
                        "seconds": round(self.elapsed_s, 3)}
                if writer is not None:
                    writer.writerow({k: last.get(k, 0.0) for k in self.columns})
                    log_file.flush()
                self.history.append(last)
                window.append(last["total"])
                progress.update(self.step, f"loss {last['total']:.4f} {self.elapsed_s / max(self.step, 1):.2f} s/it"
                                + (" (frozen)" if frozen else ""))
                if self.step % cfg.checkpoint_every == 0 or self.step == cfg.steps:
                    self._checkpoint(sum(window) / len(window), periodic=self.step % cfg.checkpoint_every == 0)
                    window = []
        return last

    def _train_step(self, batches: list[dict[str, torch.Tensor]], frozen: bool) -> dict[str, float]:
        """One optimisation step over this process's micro-batches; the losses summed over every process."""
        self.model.train()
        self._set_frozen(frozen)
        for group in self.optimizer.param_groups:
            group["lr"] = warmup_lr(self.config.lr, self.step + 1, self.config.warmup_steps)
        batches = [{k: v.to(self.device, non_blocking=True) for k, v in batch.items()} for batch in batches]
        share = self._share(batches)
        self.optimizer.zero_grad(set_to_none=True)
        sums: dict[str, torch.Tensor] = {}
        for i, batch in enumerate(batches):
            # Gradients are all-reduced once per step, after the last micro-batch.
            sync = i == len(batches) - 1 or not self.processes.distributed
            with (contextlib.nullcontext() if sync else self.forward_model.no_sync()), \
                    torch.autocast(self.device.type, enabled=self.config.amp):
                losses = self.task(self.forward_model, batch, share)
            # DDP averages the gradients over the processes; the step's loss is their sum.
            self.scaler.scale(losses["total"] * self.processes.world_size).backward()
            for k, v in losses.items():
                sums[k] = sums[k] + v.detach() if k in sums else v.detach()
        self.scaler.step(self.optimizer)
        self.scaler.update()
        names = list(sums)
        totals = all_sum(torch.stack([sums[k].float() for k in names]))
        return {k: float(v) for k, v in zip(names, totals.tolist(), strict=True)}

    def _share(self, batches: list[dict[str, torch.Tensor]]) -> StepShare:
        """The valid-cell counts of the whole step (every micro-batch of every process)."""
        masks = self.task.valid_masks
        counts = all_sum(torch.stack([sum(valid_cells(batch[m]).sum() for batch in batches) for m in masks]))
        return StepShare(self.accumulation * self.processes.world_size, dict(zip(masks, counts, strict=True)))

    def _checkpoint(self, mean_loss: float, periodic: bool) -> None:
        """last + (every K steps) step_N + best, where best = the lowest mean training loss since the last one.

        Every process takes part (their generators' states are gathered); rank 0 alone writes.
        """
        improved = mean_loss < self.best_loss
        self.best_loss = min(self.best_loss, mean_loss)
        rank_states = gather(self._rng_state())
        if not self.processes.is_main:
            return
        state = {"epoch": self._epoch(), "global_step": self.step, "optimizer_state_dict": self.optimizer.state_dict(),
                 "fitness": -mean_loss, "best_loss": self.best_loss, "elapsed_s": self.elapsed_s,
                 "torch_rng_state": torch.get_rng_state(), "rank_rng_states": rank_states,
                 "train_args": dict(self.config.args), "warmup_steps": self.config.warmup_steps,
                 "inference": PACKAGE_SETTINGS,  # what this package's networks are measured with (README, Weights)
                 **self.config.record}
        if self.config.amp:
            state["grad_scaler_state"] = self.scaler.state_dict()
        network = network_of(self.model)
        save_checkpoint(self.out / "last.pth.tar", network, self.names, **state)
        if periodic:
            save_checkpoint(self.out / "checkpoints" / f"step_{self.step:07d}.pth.tar", network, self.names, **state)
        if improved:
            save_checkpoint(self.out / "best.pth.tar", network, self.names, **state)
        plot_losses(self.history, self.columns[1:-2], self.out / "loss_curves.png")

    def _epoch(self) -> int:
        length = len(self.dataset)
        return self.step * self.config.batch // length if 0 < length < 10**8 else 0

    def _write_log(self) -> None:
        with atomic_path(self.out / "log.csv") as tmp, tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.columns)
            writer.writeheader()
            for row in self.history:
                writer.writerow({k: row.get(k, 0.0) for k in self.columns})


def plot_losses(history: Sequence[dict[str, float]], names: Sequence[str], path: Path) -> None:
    """PNG of each loss against the step (log scale), raw and as a moving average of 5% of the run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not history:
        return
    steps = [row["step"] for row in history]
    width = max(1, len(history) // 20)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name in names:
        values = [row.get(name, 0.0) for row in history]
        if max(values) <= 0:
            continue
        smooth = [sum(values[max(0, i - width + 1):i + 1]) / len(values[max(0, i - width + 1):i + 1])
                  for i in range(len(values))]
        (line,) = ax.plot(steps, smooth, label=name, linewidth=1.5)
        ax.plot(steps, values, color=line.get_color(), alpha=0.25, linewidth=0.7)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("training loss")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
