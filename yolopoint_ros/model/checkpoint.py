"""Checkpoint I/O in the official YOLOPoint layout (`torch.save` of a dict with `model_state_dict`, `names`, ...).

Our files add one entry, `inference`: the post-processing settings the network was tuned with
(features/yolopoint_config.py, WEIGHT_SETTINGS); official files have none. The official loader ignores it.

Files are loaded with `torch.load(weights_only=True)`: a file that needs arbitrary unpickling is refused.
"""

from __future__ import annotations

import os
import pickle
import pickletools
import warnings
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from yolopoint_ros.data.atomic import atomic_path
from yolopoint_ros.errors import CheckpointError
from yolopoint_ros.model.network import VARIANTS, YOLOPoint, scaled_sizes

IGNORED_CLASS = "DontCare"  # KITTI's label for unlabelled regions: a Detect channel, never shown to users

# Plain numpy scalars and dtypes appear in official training metrics; they cannot run code. Files written
# with numpy 1 name the scalar constructor numpy.core.multiarray.scalar, numpy 2 moved it to numpy._core.
try:
    from numpy._core.multiarray import scalar as _numpy_scalar
except ImportError:  # numpy 1 (e.g. Ubuntu 24.04's, which ROS Jazzy uses)
    from numpy.core.multiarray import scalar as _numpy_scalar
_SAFE_NUMPY_GLOBALS = [
    _numpy_scalar,
    (_numpy_scalar, "numpy.core.multiarray.scalar"),
    np.dtype,
] + [type(np.dtype(t)) for t in (np.float16, np.float32, np.float64, np.int32, np.int64, np.bool_)]


@dataclass(frozen=True)
class CheckpointInfo:
    """What a checkpoint says about itself. `names` are the user-facing classes (no DontCare)."""

    path: Path
    variant: str
    num_classes: int
    names: tuple[str, ...]
    file_names: tuple[str, ...]  # the class list as stored, one per Detect class channel
    epoch: int | None = None
    extra: dict = field(default_factory=dict, repr=False)
    inference: dict | None = None  # the file's `inference` entry; None in official checkpoints


def _read(path: Path) -> object:
    if path.is_dir():
        raise CheckpointError(f"{path}: is a folder; pass a YOLOPoint .pth.tar file")
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found; pass an existing YOLOPoint .pth.tar file")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{path}: empty file, not a checkpoint; download or save it again")
    try:
        with torch.serialization.safe_globals(_SAFE_NUMPY_GLOBALS), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch's notes on pickle protocols: the refusal below says it all
            return torch.load(path, map_location="cpu", weights_only=True)
    except PermissionError as exc:
        raise CheckpointError(f"{path}: cannot be read ({exc.strerror}); check its permissions") from exc
    except pickle.UnpicklingError as exc:
        if _needs_code(path, exc):
            raise CheckpointError(
                f"{path}: refused, the file needs arbitrary unpickling (it may run code); only plain "
                "tensors and containers are loaded. Re-save it as a plain state_dict"
            ) from exc
        raise _unreadable(path, "no torch.save data") from exc
    except Exception as exc:  # damaged files fail inside torch's zip and pickle readers with assorted errors
        raise _unreadable(path, f"{type(exc).__name__}: {str(exc).split('.')[0]}") from exc


def _unreadable(path: Path, reason: str) -> CheckpointError:
    return CheckpointError(f"{path}: not a readable torch checkpoint (truncated, corrupt or another format: "
                           f"{reason}); download or save it again")


def _needs_code(path: Path, exc: pickle.UnpicklingError) -> bool:
    """Whether torch refused a pickle for what it would import (a global outside the allowed ones), rather than
    for bytes that are no pickle at all: torch says the first in its message; a bare pickle (not torch.save's
    layout) it refuses at its first opcode, so that one is parsed here for the opcodes that import or call."""
    if "GLOBAL" in str(exc):
        return True
    if zipfile.is_zipfile(path):
        return False
    try:
        opcodes = {opcode.name for opcode, _, _ in pickletools.genops(path.read_bytes())}
    except Exception:  # noqa: BLE001 (not a pickle stream: corrupt, or another format)
        return False
    return bool(opcodes & {"GLOBAL", "STACK_GLOBAL", "INST", "OBJ", "REDUCE", "NEWOBJ", "NEWOBJ_EX"})


def _state_dict_of(payload: object, path: Path) -> dict[str, torch.Tensor]:
    state = payload.get("model_state_dict", payload) if isinstance(payload, dict) else None
    if not isinstance(state, dict) or not state or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(
            f"{path}: no YOLOPoint state_dict inside (expected a dict with 'model_state_dict' of tensors)"
        )
    if not any(k.startswith("model.") for k in state):
        state = {f"model.{k}": v for k, v in state.items()}  # a bare YOLOPointNet state_dict
    return state


def infer_variant(state: dict[str, torch.Tensor], path: Path) -> str:
    """The variant whose first-layer width matches `model.Conv1.conv.weight`."""
    try:
        c1 = state["model.Conv1.conv.weight"].shape[0]
    except KeyError:
        raise CheckpointError(f"{path}: model.Conv1.conv.weight is missing; not a YOLOPoint checkpoint") from None
    for variant in VARIANTS:
        if scaled_sizes(variant)[0][0] == c1:
            return variant
    raise CheckpointError(f"{path}: first layer has {c1} channels, which matches no variant n/s/m/l")


def infer_num_classes(state: dict[str, torch.Tensor], path: Path) -> int:
    """From `model.Detect.m.0.bias`, which has 3·(5 + nc) entries."""
    bias = state.get("model.Detect.m.0.bias")
    if bias is None or bias.numel() % 3 or bias.numel() // 3 <= 5:
        raise CheckpointError(f"{path}: model.Detect.m.0.bias is missing or not 3·(5+nc) long")
    return bias.numel() // 3 - 5


def load_checkpoint(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[YOLOPoint, CheckpointInfo]:
    """Load an official or our own YOLOPoint checkpoint (strict), in eval mode on `device`."""
    path = Path(path)
    payload = _read(path)
    state = _state_dict_of(payload, path)
    meta = payload if isinstance(payload, dict) and "model_state_dict" in payload else {}
    variant = str(meta.get("version") or infer_variant(state, path)).lower()
    if variant not in VARIANTS:
        raise CheckpointError(f"{path}: version {variant!r} is not one of n/s/m/l")
    num_classes = infer_num_classes(state, path)
    file_names = _class_names(meta, num_classes)
    model = YOLOPoint(variant, num_classes)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: state_dict does not fit YOLOPoint-{variant.upper()}: {exc}") from exc
    model.to(device).eval()
    names = tuple(n for n in file_names if n != IGNORED_CLASS)
    extra = {k: v for k, v in meta.items() if k in ("model_name", "config", "fitness", "global_step")}
    epoch = meta.get("epoch")
    inference = meta.get("inference")
    if inference is not None and not isinstance(inference, dict):
        raise CheckpointError(f"{path}: its 'inference' entry is a {type(inference).__name__}, not a dict of "
                              "settings; rewrite it with `yolopoint_weights strip IN OUT --yolopoint NAME=VALUE`")
    info = CheckpointInfo(path, variant, num_classes, names, file_names,
                          int(epoch) if isinstance(epoch, (int, float)) else None, extra, inference)
    return model, info


def _class_names(meta: dict, num_classes: int) -> tuple[str, ...]:
    names = meta.get("names") or (meta.get("config") or {}).get("names")
    if isinstance(names, dict):  # YOLOv5 style {id: name}
        names = [names[k] for k in sorted(names)]
    if not isinstance(names, (list, tuple)) or len(names) != num_classes:
        return tuple(f"class{i}" for i in range(num_classes))
    return tuple(str(n) for n in names)


def save_checkpoint(path: str | os.PathLike, model: YOLOPoint, names: list[str] | tuple[str, ...],
                    inference: Mapping[str, object] | None = None, **training_state: object) -> None:
    """Write `model` in the official layout, atomically; `inference` (the settings it was tuned with) becomes the
    `inference` entry, None writes none; `training_state` adds epoch, optimizer state..."""
    if len(names) != model.num_classes:
        raise CheckpointError(f"{path}: {len(names)} class names for a model with {model.num_classes} classes")
    payload = {
        "model_state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "names": list(names),
        "version": model.variant,
        "model_name": "YOLOPoint",
        "config": {"model": {"name": "YOLOPoint", "version": model.variant}, "names": list(names)},
        **({} if inference is None else {"inference": dict(inference)}),
        **training_state,
    }
    try:
        with atomic_path(path) as tmp:
            torch.save(payload, tmp)
    except RuntimeError as exc:  # torch's zip writer reports a failed write (full disk, file-size limit) so
        raise CheckpointError(f"{path}: cannot be written (torch's writer failed); check the free disk space "
                              "and the file-size limit (ulimit -f)") from exc
