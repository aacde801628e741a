"""The training loop: tasks (shapes, joint), Adam, freezing, checkpoints (official layout), CSV log, PNG curves, resume.

A run lives in one folder: `last.pth.tar`, `best.pth.tar`, `checkpoints/step_NNNNNNN.pth.tar`, `log.csv` and
`loss_curves.png`. Samples are drawn by global position, so `--resume` continues the same sample stream.
"""

from __future__ import annotations

import csv
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch

from yolopoint_ros.data.atomic import atomic_path
from yolopoint_ros.errors import CheckpointError, ConfigError
from yolopoint_ros.model import YOLOPoint, save_checkpoint
from yolopoint_ros.model.device import resolve_device
from yolopoint_ros.progress import ProgressBar
from yolopoint_ros.train.datasets import collate
from yolopoint_ros.train.losses import (
    DEFAULT_DESCRIPTOR_LOSS,
    DescriptorLossConfig,
    descriptor_loss,
    detector_loss,
    object_loss,
)

# Modules trained by `joint` while the rest is frozen (new-class fine-tuning): the object head only.
HEAD_MODULES = ("Detect",)


# ------------------------------------------------------------------------------------------------ tasks


class ShapesTask:
    """MagicPoint: the detector loss only (keypoint head and shared backbone learn)."""

    loss_names = ("det",)

    def __call__(self, model: YOLOPoint, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out = model(batch["image"])
        det = detector_loss(out["semi"], batch["keypoint_map"], batch["valid_mask"])
        return {"total": det, "det": det}


@dataclass
class JointTask:
    """L = L_det + L_det,warp + w_desc·(L_corr + L_ncorr) + w_obj·L_obj, the pair in one forward pass."""

    desc_weight: float = 1.0
    obj_weight: float = 1.0
    descriptor: DescriptorLossConfig = DEFAULT_DESCRIPTOR_LOSS
    loss_names: tuple[str, ...] = field(default=("det", "det_warp", "desc_corr", "desc_ncorr", "box", "obj", "cls"),
                                        init=False)

    def __call__(self, model: YOLOPoint, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        images = batch["image"]
        out = model(torch.cat((images, batch["warped"])))
        semi, semi_warped = out["semi"].chunk(2)
        desc, desc_warped = out["desc"].chunk(2)
        det = detector_loss(semi, batch["keypoint_map"], batch["valid_mask"])
        det_warp = detector_loss(semi_warped, batch["warped_keypoint_map"], batch["warped_valid_mask"])
        corr, ncorr = descriptor_loss(desc, desc_warped, batch["correspondence"], batch["correspondence_valid"],
                                      self.descriptor)
        detect = model.model.Detect
        obj, parts = object_loss([m[:len(images)] for m in out["objects"]], batch["targets"], detect.anchors,
                                 detect.stride, tuple(images.shape[2:]))
        total = det + det_warp + self.desc_weight * (corr + ncorr) + self.obj_weight * obj
        return {"total": total, "det": det, "det_warp": det_warp, "desc_corr": corr, "desc_ncorr": ncorr, **parts}


Task = Callable[[YOLOPoint, dict[str, torch.Tensor]], dict[str, torch.Tensor]]


# ---------------------------------------------------------------------------------------------- trainer


@dataclass(frozen=True)
class TrainConfig:
    """One run. freeze_steps: steps at the start during which only HEAD_MODULES learn (0 = none)."""

    out_dir: Path
    steps: int
    batch: int = 8
    lr: float = 1e-3
    seed: int = 0
    device: str = "auto"
    checkpoint_every: int = 500
    workers: int = 0
    freeze_steps: int = 0
    log_every: int = 10
    args: dict = field(default_factory=dict)  # the command line, stored in every checkpoint


class Trainer:
    """Runs `task` on batches of `dataset` (items by global position) and keeps the run folder up to date."""

    def __init__(self, model: YOLOPoint, names: Sequence[str], task: Task, loss_names: Sequence[str],
                 dataset: torch.utils.data.Dataset, config: TrainConfig):
        if config.steps < 1 or config.batch < 1 or config.checkpoint_every < 1:
            raise ConfigError("--steps, --batch and --checkpoint-every must be positive integers")
        self.device = resolve_device(config.device)
        self.model = model.to(self.device)
        self.names, self.task, self.dataset, self.config = list(names), task, dataset, config
        self.columns = ["step", "total", *loss_names, "lr", "seconds"]
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.lr)
        self.step = 0
        self.elapsed_s = 0.0
        self.best_loss = float("inf")
        self.history: list[dict[str, float]] = []
        torch.manual_seed(config.seed)
        self.out = Path(config.out_dir)

    # ------------------------------------------------------------------------------------ resume

    def resume(self, path: str | os.PathLike | None = None) -> None:
        """Continue from a checkpoint this trainer wrote (default: the run folder's last.pth.tar).

        The learning rate is this trainer's config.lr, not the checkpoint's: resuming with a lower --lr is
        how a run steps its learning rate down.
        """
        path = Path(path) if path is not None else self.out / "last.pth.tar"
        if not path.is_file():
            raise CheckpointError(f"{path}: nothing to resume; start without --resume or pass the right output folder")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
            self.model.load_state_dict(payload["model_state_dict"])
            self.optimizer.load_state_dict(payload["optimizer_state_dict"])
            for group in self.optimizer.param_groups:
                group["lr"] = self.config.lr
            self.step = int(payload["global_step"])
            torch.set_rng_state(payload["torch_rng_state"])
        except (RuntimeError, KeyError, ValueError, TypeError, EOFError) as exc:
            raise CheckpointError(
                f"{path}: cannot resume from it ({exc!r}); it must be a checkpoint written by a run of the same "
                "sub-command, variant and class list (to start from official weights use --init)") from exc
        self.elapsed_s = float(payload.get("elapsed_s", 0.0))
        self.best_loss = float(payload.get("best_loss", float("inf")))
        self.history = [row for row in self._read_log() if row["step"] <= self.step]

    def _read_log(self) -> list[dict[str, float]]:
        log = self.out / "log.csv"
        if not log.is_file():
            return []
        with log.open() as f:
            return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]

    # -------------------------------------------------------------------------------------- loop

    def _set_frozen(self, frozen: bool) -> None:
        for name, module in self.model.model.named_children():
            if name in HEAD_MODULES:
                continue
            module.requires_grad_(not frozen)
            if frozen:
                module.eval()  # frozen BatchNorm keeps its statistics too

    def run(self) -> dict[str, float]:
        """Train up to config.steps; returns the last step's losses."""
        cfg = self.config
        self.out.mkdir(parents=True, exist_ok=True)
        self._write_log()  # drops rows past a resumed checkpoint
        loader = torch.utils.data.DataLoader(
            self.dataset, batch_size=cfg.batch, sampler=range(self.step * cfg.batch, cfg.steps * cfg.batch),
            num_workers=cfg.workers, collate_fn=collate, drop_last=True)
        progress = ProgressBar(cfg.steps, "train", "steps", every=cfg.log_every)
        started = time.perf_counter() - self.elapsed_s
        window: list[float] = []
        last: dict[str, float] = {}
        with (self.out / "log.csv").open("a", newline="") as log_file:
            writer = csv.DictWriter(log_file, fieldnames=self.columns)
            for batch in loader:
                frozen = self.step < cfg.freeze_steps
                self.model.train()
                self._set_frozen(frozen)
                batch = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
                losses = self.task(self.model, batch)
                self.optimizer.zero_grad(set_to_none=True)
                losses["total"].backward()
                self.optimizer.step()
                self.step += 1
                self.elapsed_s = time.perf_counter() - started
                last = {"step": self.step, **{k: float(v.detach()) for k, v in losses.items()},
                        "lr": self.optimizer.param_groups[0]["lr"], "seconds": round(self.elapsed_s, 3)}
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

    def _checkpoint(self, mean_loss: float, periodic: bool) -> None:
        """last + (every K steps) step_N + best, where best = the lowest mean training loss since the last one."""
        improved = mean_loss < self.best_loss
        self.best_loss = min(self.best_loss, mean_loss)
        state = {"epoch": self._epoch(), "global_step": self.step, "optimizer_state_dict": self.optimizer.state_dict(),
                 "fitness": -mean_loss, "best_loss": self.best_loss, "elapsed_s": self.elapsed_s,
                 "torch_rng_state": torch.get_rng_state(), "train_args": dict(self.config.args)}
        save_checkpoint(self.out / "last.pth.tar", self.model, self.names, **state)
        if periodic:
            save_checkpoint(self.out / "checkpoints" / f"step_{self.step:07d}.pth.tar", self.model, self.names, **state)
        if improved:
            save_checkpoint(self.out / "best.pth.tar", self.model, self.names, **state)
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
