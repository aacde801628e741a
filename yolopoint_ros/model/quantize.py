"""int8 form of the exported network: ONNX Runtime static quantization, calibrated on synthetic frames.

Weights int8 per output channel, activations uint8 with the min/max ranges they take on kitti_synth frames of
development seeds (never the README's evaluation seeds). The heads' last convolutions and everything after
them stay float32: the keypoint logits, the descriptors and their normalisation, and Detect's box decoding in
pixels (8 bits cannot hold 0-1216 px; quantized, the heads moved boxes by ~5 px and added ~15 % keypoints).
Deterministic: the same weights, frames and onnxruntime version give the same file, so it is cached.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

# kitti_synth development worlds (scenario, seed) and the frames of each whose two grey images calibrate.
CALIBRATION_WORLDS = (("urban", 3), ("highway", 2), ("alongside", 1))
CALIBRATION_FRAMES = (5, 20)
# Convolutions whose outputs are the heads' results: these and every node after them stay float32.
FLOAT_HEADS = ("/ConvDet/", "/ConvDesc/", "/Detect/")


def int8_name(source: Path) -> Path:
    """Where the int8 form of the exported network `source` is cached: beside it, named by what shapes it."""
    import onnxruntime

    recipe = f"onnxruntime {onnxruntime.__version__} {CALIBRATION_WORLDS} {CALIBRATION_FRAMES} {FLOAT_HEADS}"
    return source.with_name(f"{source.stem}_int8_{hashlib.sha256(recipe.encode()).hexdigest()[:8]}.onnx")


def calibration_inputs(stride: int = 32, channels: int = 3) -> np.ndarray:
    """N×C×H×W float32 network inputs: the grey kitti_synth images of CALIBRATION_WORLDS in all `channels`
    channels, in [0, 1], cut to multiples of `stride` (the network's input, as the frontend's pre-processing
    makes it)."""
    from yolopoint_ros.data.synth.world import build_world

    images = []
    for scenario, seed in CALIBRATION_WORLDS:
        world = build_world(scenario, seed, max(CALIBRATION_FRAMES) + 1)
        for index in CALIBRATION_FRAMES:
            images += world.frame(index).images[:2]
    height, width = (side // stride * stride for side in images[0].shape)
    grey = np.stack([image[:height, :width] for image in images]).astype(np.float32) / 255.0
    return np.repeat(grey[:, None], channels, axis=1)


def float_nodes(graph) -> list[str]:
    """Names of the nodes kept float32: the FLOAT_HEADS convolutions and every node that depends on them."""
    tainted: set[str] = set()
    names = []
    for node in graph.node:  # ONNX nodes are in topological order
        head = node.op_type == "Conv" and any(part in node.name for part in FLOAT_HEADS)
        if head or tainted.intersection(node.input):
            tainted.update(node.output)
            names.append(node.name)
    return names


def inline_shared_initializers(graph) -> None:
    """Replace each Identity of an initializer by a copy of it under the Identity's output name.

    The exporter shares equal tensors (e.g. the zero biases of an untrained network) through Identity nodes; the
    quantizer needs every Conv's bias as an initializer, and a Conv without one is left unfused in float32.
    """
    import onnx

    initializers = {tensor.name: tensor for tensor in graph.initializer}
    for node in [node for node in graph.node if node.op_type == "Identity" and node.input[0] in initializers]:
        tensor = onnx.TensorProto()
        tensor.CopyFrom(initializers[node.input[0]])
        tensor.name = node.output[0]
        graph.initializer.append(tensor)
        graph.node.remove(node)


def quantize_int8(source: str | os.PathLike, path: str | os.PathLike, inputs: np.ndarray) -> None:
    """Write the int8 (QDQ) form of the exported network at `source` to `path`, calibrated on `inputs`."""
    import onnx
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

    class Frames(CalibrationDataReader):
        def __init__(self):
            self.batches = iter(inputs[i:i + 1] for i in range(len(inputs)))

        def get_next(self):
            batch = next(self.batches, None)
            return None if batch is None else {"image": batch}

    model = onnx.load(os.fspath(source))
    inline_shared_initializers(model.graph)
    quantize_static(model, os.fspath(path), Frames(), quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                    nodes_to_exclude=float_nodes(model.graph))
