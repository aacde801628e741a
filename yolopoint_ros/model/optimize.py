"""Inference-only forms of a YOLOPoint network: BatchNorm folded into the convolutions, channels_last, ONNX Runtime
(float32, or int8 by model/quantize.py), OpenVINO bfloat16.

Each takes a trained YOLOPoint and returns a module x -> {semi, desc, objects} with its eval-mode outputs;
the model handed in is never changed. Names of `BACKENDS` are in features/yolopoint_config.py (torch-free).
"""

from __future__ import annotations

import copy
import hashlib
import importlib.util
import os
import tempfile
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
from torch import nn

from yolopoint_ros.data.atomic import atomic_path
from yolopoint_ros.errors import ConfigError
from yolopoint_ros.model.blocks import Conv
from yolopoint_ros.model.network import YOLOPoint
from yolopoint_ros.model.quantize import calibration_inputs, int8_name, quantize_int8
from yolopoint_ros.model.weights import default_cache_dir

ONNX_OUTPUTS = ("semi", "desc", "objects")
ONNX_OPSET = 17


def fold_batchnorm(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> nn.Conv2d:
    """A Conv2d with bias computing bn(conv(x)) in eval mode: w' = w·γ/σ, b' = β + (b - μ)·γ/σ.

    Folded in float32 (an fp16 σ would lose digits), then stored in the convolution's dtype.
    """
    scale = bn.weight.float() / torch.sqrt(bn.running_var.float() + bn.eps)
    bias = conv.bias.float() if conv.bias is not None else torch.zeros_like(scale)
    fused = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding,
                      conv.dilation, conv.groups, bias=True, padding_mode=conv.padding_mode)
    with torch.no_grad():
        fused.weight.copy_(conv.weight.float() * scale.view(-1, 1, 1, 1))
        fused.bias.copy_(bn.bias.float() + (bias - bn.running_mean.float()) * scale)
    return fused.to(device=conv.weight.device, dtype=conv.weight.dtype)


def fuse_batchnorm(model: YOLOPoint) -> YOLOPoint:
    """An eval-mode copy of `model` whose Conv blocks have BatchNorm folded in (bn becomes Identity).

    Module names and the forward function stay those of the network; only the copy changes, so the
    original can still be trained or saved.
    """
    fused = copy.deepcopy(model).eval()
    for module in fused.modules():
        if isinstance(module, Conv) and isinstance(module.bn, nn.BatchNorm2d):
            module.conv = fold_batchnorm(module.conv, module.bn)
            module.bn = nn.Identity()
    return fused


class _NetworkWrapper(nn.Module):
    """A backend around a YOLOPoint copy in `network`: it answers for the network's attributes."""

    network: YOLOPoint

    @property
    def descriptor_dim(self) -> int:
        return self.network.descriptor_dim

    @property
    def num_classes(self) -> int:
        return self.network.num_classes


class ChannelsLast(_NetworkWrapper):
    """An eval-mode copy of the network in NHWC memory layout, fed NHWC inputs (fast on GPUs, slow on this CPU)."""

    def __init__(self, model: YOLOPoint):
        super().__init__()
        self.network = copy.deepcopy(model).eval().to(memory_format=torch.channels_last)

    def forward(self, x: torch.Tensor) -> dict:
        return self.network(x.contiguous(memory_format=torch.channels_last))

    def keypoints(self, x: torch.Tensor) -> dict:
        return self.network.keypoints(x.contiguous(memory_format=torch.channels_last))


class OnnxNetwork(_NetworkWrapper):
    """The BN-fused network exported to ONNX (dynamic batch, height and width) and run by ONNX Runtime on CPU.

    Returns torch tensors like the torch model; `objects` is (decoded, []) as Detect's raw maps are not
    exported. `keypoints` runs a second graph cut from the first (`semi` and `desc` only, no detector). A
    1-channel (grey) input runs graphs exported for it (model/network.py, `_stem`). Each pair of graphs is
    exported on its first use and cached under `cache_dir` by a hash of the weights, so a restart skips it.
    `network` (the fused torch copy) is kept for its attributes and parameters only; it is not run. A batch of
    several images (the stereo pair) runs as parts side by side on `threads` (default: torch's count), see _OrtGraph;
    `split_batches=False` runs it as one batch on all of them instead (the "before" row of bench_vo_step.py).

    With int8, both graphs are the int8 form of the export (model/quantize.py; backend 'onnx_int8'): not within
    test_optimize's fp32 tolerance, its effect on keypoints, descriptors, boxes and VO accuracy is measured in
    bench/README.md; an option, never `auto`.
    """

    def __init__(self, model: YOLOPoint, threads: int | None = None, cache_dir: str | os.PathLike | None = None,
                 int8: bool = False, split_batches: bool = True):
        super().__init__()
        if not onnx_available():
            backend = "onnx_int8" if int8 else "onnx"
            raise ConfigError(f"backend {backend!r} needs onnxruntime and onnx: pip install onnxruntime onnx (the "
                              "package's `onnx` extra), or use backend 'fused'")
        self.network = fuse_batchnorm(model).cpu().float()
        threads = threads or torch.get_num_threads()
        pool = (ThreadPoolExecutor(threads - 1, thread_name_prefix="yolopoint-onnx")
                if threads > 1 and split_batches else None)
        self._graphs = _GraphCache(self.network, cache_dir, lambda path: _OrtGraph(path, threads, pool), int8)

    def forward(self, x: torch.Tensor) -> dict:
        semi, desc, decoded = self._graphs.whole(x).run(_numpy_input(x))
        return {"semi": torch.from_numpy(semi), "desc": torch.from_numpy(desc),
                "objects": (torch.from_numpy(decoded), [])}

    def keypoints(self, x: torch.Tensor) -> dict:
        semi, desc = self._graphs.keypoint_part(x).run(_numpy_input(x))
        return {"semi": torch.from_numpy(semi), "desc": torch.from_numpy(desc)}


class _OrtGraph:
    """One exported graph in ONNX Runtime on `threads` cores. A single image runs on all of them (intra-op); a batch
    of several (the stereo pair) is split into min(batch, threads) parts that run side by side, each on a session of
    threads // parts threads: the first on the calling thread, the others on `pool` (threads - 1 workers; without a
    pool, the batch runs as one).

    A multi-threaded run meets at a barrier after each of the graph's ~200 operators and wakes its blocked threads
    every time; one-thread runs side by side never wait for each other: the stereo VO step took 0.73-0.97x the time
    of the pair batched on 2 threads (bench/README.md, "The stereo pair as two one-thread runs"). Each image's
    outputs are the batched run's to the bit (ONNX Runtime's CPU kernels compute every image alike).
    """

    def __init__(self, path: Path, threads: int, pool: ThreadPoolExecutor | None):
        self.path, self.threads, self.pool = path, threads, pool
        self.one_image = _ort_session(path, threads)
        self.side_by_side: dict[int, list] = {}  # parts -> one session per part, made on first use (never in mono)

    def run(self, images: np.ndarray) -> list[np.ndarray]:
        """B×C×H×W float32 -> the graph's outputs, each with the batch in its first axis."""
        parts = min(len(images), self.threads)
        if self.pool is None or parts == 1:
            return self.one_image.run(None, {"image": images})
        if parts not in self.side_by_side:
            self.side_by_side[parts] = [_ort_session(self.path, self.threads // parts) for _ in range(parts)]
        sessions, chunks = self.side_by_side[parts], np.array_split(images, parts)
        others = [self.pool.submit(session.run, None, {"image": chunk})
                  for session, chunk in zip(sessions[1:], chunks[1:], strict=True)]
        runs = [sessions[0].run(None, {"image": chunks[0]}), *(other.result() for other in others)]
        return [np.concatenate(outputs) for outputs in zip(*runs, strict=True)]


def _ort_session(path: Path, threads: int):
    """An ONNX Runtime CPU session of the graph at `path` on `threads` intra-op threads, all optimisations on."""
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.graph_optimization_level = onnxruntime.GraphOptimizationLevel.ORT_ENABLE_ALL
    # Idle ORT threads busy-wait by default: on a small CPU shared with DDS and OpenCV that steals the cores the
    # rest of the VO step needs.
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return onnxruntime.InferenceSession(os.fspath(path), options, providers=["CPUExecutionProvider"])


class OpenvinoNetwork(_NetworkWrapper):
    """The same two ONNX graphs compiled by OpenVINO for the CPU with a bfloat16 inference precision hint: on a
    CPU with AVX-512 BF16 or AMX the convolutions run in bfloat16 (accumulating in float32).

    Not within test_optimize's fp32 tolerance (bfloat16 keeps 8 bits of mantissa): its effect on keypoints,
    descriptors, boxes and VO accuracy is measured in bench/README.md; it is an option, never `auto`.
    """

    def __init__(self, model: YOLOPoint, threads: int | None = None, cache_dir: str | os.PathLike | None = None):
        super().__init__()
        if not openvino_available():
            raise ConfigError("backend 'openvino_bf16' needs OpenVINO and onnx: pip install openvino onnx (the "
                              "package's `openvino` extra), or use backend 'onnx'")
        import openvino

        core = openvino.Core()
        if "BF16" not in core.get_property("CPU", "OPTIMIZATION_CAPABILITIES"):
            raise ConfigError("backend 'openvino_bf16' needs a CPU with bfloat16 instructions (AVX-512 BF16 or "
                              "AMX), which this one lacks: use backend 'onnx'")
        self.network = fuse_batchnorm(model).cpu().float()
        # No pinning of threads to cores: on a small CPU shared with DDS and OpenCV a pinned thread waits.
        config = {"INFERENCE_PRECISION_HINT": "bf16", "INFERENCE_NUM_THREADS": threads or torch.get_num_threads(),
                  "PERFORMANCE_HINT": "LATENCY", "ENABLE_CPU_PINNING": False}
        self._graphs = _GraphCache(self.network, cache_dir,
                                   lambda path: core.compile_model(os.fspath(path), "CPU", config))

    def forward(self, x: torch.Tensor) -> dict:
        compiled = self._graphs.whole(x)
        out = compiled({"image": _numpy_input(x)})
        semi, desc, decoded = (torch.from_numpy(out[compiled.output(name)]) for name in ONNX_OUTPUTS)
        return {"semi": semi, "desc": desc, "objects": (decoded, [])}

    def keypoints(self, x: torch.Tensor) -> dict:
        compiled = self._graphs.keypoint_part(x)
        out = compiled({"image": _numpy_input(x)})
        return {name: torch.from_numpy(out[compiled.output(name)]) for name in ("semi", "desc")}


def _numpy_input(x: torch.Tensor):
    return x.detach().cpu().float().numpy()


class _GraphCache:
    """The loaded graphs of an exported network, per input channel count (3, or 1 for grey): `load` applied to
    the whole network's ONNX file and to its keypoint graph's, from the file cache (exported when absent), on
    the first input with that many channels."""

    def __init__(self, network: YOLOPoint, cache_dir: str | os.PathLike | None, load, int8: bool = False):
        self.network, self.load, self.int8 = network, load, int8
        self.cache_dir = Path(cache_dir) if cache_dir else default_cache_dir() / "onnx"
        self.loaded: dict[int, tuple] = {}

    def whole(self, x: torch.Tensor):
        return self._graphs(x.shape[1])[0]

    def keypoint_part(self, x: torch.Tensor):
        return self._graphs(x.shape[1])[1]

    def _graphs(self, channels: int) -> tuple:
        if channels not in self.loaded:
            try:
                full, keypoints = cached_onnx(self.network, self.cache_dir, self.int8, channels)
                self.loaded[channels] = self.load(full), self.load(keypoints)
            except OSError:  # no writable cache (e.g. a read-only home): export for this process only
                with tempfile.TemporaryDirectory() as tmp:
                    full, keypoints = cached_onnx(self.network, Path(tmp), self.int8, channels)
                    self.loaded[channels] = self.load(full), self.load(keypoints)
        return self.loaded[channels]


def cached_onnx(model: YOLOPoint, cache_dir: Path, int8: bool = False, channels: int = 3) -> tuple[Path, Path]:
    """The ONNX files of `model` for inputs of `channels` channels (3, or 1 for grey) in `cache_dir` (the whole
    network, and its keypoint graph), exported (atomically) when absent; named by a weights hash. With int8,
    those of its int8 form (quantized from the export when absent, model/quantize.py)."""
    digest = hashlib.sha256(f"{torch.__version__} opset {ONNX_OPSET} {model.variant}".encode())
    for name, tensor in model.state_dict().items():
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    grey = "_grey" if channels == 1 else ""
    target = cache_dir / f"yolopoint_{model.variant}_{digest.hexdigest()[:16]}{grey}.onnx"
    if not target.is_file():
        with atomic_path(target) as tmp:
            export_onnx(model, tmp, channels=channels)
    if int8:
        source, target = target, int8_name(target)
        if not target.is_file():
            with atomic_path(target) as tmp:
                quantize_int8(source, tmp, calibration_inputs(channels=channels))
    keypoints = target.with_name(f"{target.stem}_keypoints.onnx")
    if not keypoints.is_file():
        with atomic_path(keypoints) as tmp:
            cut_keypoint_graph(target, tmp)
    return target, keypoints


def cut_keypoint_graph(source: str | os.PathLike, path: str | os.PathLike) -> None:
    """Write the part of the exported network that `semi` and `desc` depend on: the backbone to stride 8 and
    the keypoint and descriptor heads, without the detector's neck and head (~45 % of the whole network)."""
    import onnx.utils

    onnx.utils.extract_model(os.fspath(source), os.fspath(path), ["image"], ["semi", "desc"])


class _OnnxOutputs(nn.Module):
    """The network with a tuple output (semi, desc, decoded boxes), which is what ONNX export needs."""

    def __init__(self, model: YOLOPoint):
        super().__init__()
        self.model = model

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        outputs = self.model(x)
        return outputs["semi"], outputs["desc"], outputs["objects"][0]


def export_onnx(model: YOLOPoint, path: str | os.PathLike, height: int = 64, width: int = 128,
                channels: int = 3) -> None:
    """Write `model` (eval mode, CPU fp32) as ONNX with dynamic batch/height/width; outputs ONNX_OUTPUTS.

    The example size only sets what is traced (small is quicker); the graph takes any multiple of 32, with
    `channels` input channels (1: a grey image, Conv1's kernel summed over its three channels).
    """
    if channels == 1:
        model = copy.deepcopy(model)
        model.model.with_grey_input()
    example = torch.zeros(1, channels, height, width)
    axes = {"image": {0: "batch", 2: "height", 3: "width"}, "semi": {0: "batch", 2: "h8", 3: "w8"},
            "desc": {0: "batch", 2: "h8", 3: "w8"}, "objects": {0: "batch", 1: "boxes"}}
    # The TorchScript exporter (deprecated, still in torch 2.13) works offline; the dynamo one needs onnxscript.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", torch.jit.TracerWarning)  # `_stem` reads the channel count, fixed per graph
        torch.onnx.export(_OnnxOutputs(model.eval()), (example,), os.fspath(path), input_names=["image"],
                          output_names=list(ONNX_OUTPUTS), dynamic_axes=axes, opset_version=ONNX_OPSET,
                          dynamo=False)


def onnx_available() -> bool:
    """Whether the 'onnx' backend can run here (onnxruntime and onnx are installed)."""
    return all(importlib.util.find_spec(name) is not None for name in ("onnxruntime", "onnx"))


def openvino_available() -> bool:
    """Whether OpenVINO and onnx are installed (the 'openvino_bf16' backend also needs a bfloat16 CPU)."""
    return all(importlib.util.find_spec(name) is not None for name in ("openvino", "onnx"))


def default_backend(device: torch.device) -> str:
    """The fastest correct backend measured (bench/README.md): onnx on CPU when installed, else fused."""
    return "onnx" if device.type == "cpu" and onnx_available() else "fused"


def resolve_backend(backend: str, device: torch.device) -> str:
    """The backend that runs: `backend`, or for 'auto' the default on `device`."""
    return default_backend(device) if backend == "auto" else backend


def prepare_network(model: YOLOPoint, backend: str, device: torch.device) -> nn.Module:
    """The module that runs `model` (already on `device`, eval mode) with the named backend ('auto' resolved)."""
    backend = resolve_backend(backend, device)
    if backend == "eager":
        return model
    if backend == "fused":
        return fuse_batchnorm(model)
    if backend == "channels_last":
        return ChannelsLast(model)
    if backend in ("onnx", "onnx_int8", "openvino_bf16") and device.type != "cpu":
        raise ConfigError(f"backend {backend!r} runs on the CPU only, but device is {device}: use backend 'fused'")
    if backend in ("onnx", "onnx_int8"):
        return OnnxNetwork(model, int8=backend == "onnx_int8")
    if backend == "openvino_bf16":
        return OpenvinoNetwork(model)
    raise ConfigError(f"backend {backend!r} is unknown: use auto, eager, fused, channels_last, onnx, onnx_int8 or "
                      "openvino_bf16")
