"""Inference backends (model/optimize.py) give the eager fp32 network's outputs, and the CPU NMS fast path is exact."""

import os
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.errors import ConfigError
from yolopoint_ros.features.postprocess import square_max
from yolopoint_ros.features.preprocess import preprocess
from yolopoint_ros.features.yolopoint import YoloPointFrontend
from yolopoint_ros.features.yolopoint_config import YoloPointConfig
from yolopoint_ros.model import build_model
from yolopoint_ros.model.optimize import (
    ChannelsLast,
    OnnxNetwork,
    default_backend,
    fuse_batchnorm,
    onnx_available,
    openvino_available,
    prepare_network,
)
from yolopoint_ros.model.quantize import FLOAT_HEADS, inline_shared_initializers

BACKENDS = ["fused", "channels_last"] + (["onnx"] if onnx_available() else [])
# Tolerances against eager fp32 (the promise of YoloPointConfig.backend). Measured on this model: semi and desc
# differ by < 5e-6, decoded boxes (pixels) by < 1e-4; all 92 keypoints are found again at 0.0 px and descriptor
# cosines are > 0.99999.
NETWORK_ATOL = 1e-4
KEYPOINT_PX = 0.5
KEYPOINTS_FOUND = 0.99
DESCRIPTOR_COSINE = 0.999


@pytest.fixture(scope="module")
def model():
    """A random YOLOPoint-N with trained-looking BatchNorm statistics and a keypoint head that has peaks."""
    torch.manual_seed(0)
    model = build_model("n").eval()
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, torch.nn.BatchNorm2d):
                module.running_mean.uniform_(-0.2, 0.2)
                module.running_var.uniform_(0.5, 2.0)
                module.weight.uniform_(0.5, 1.5)
                module.bias.uniform_(-0.2, 0.2)
        model.model.ConvDet.weight.mul_(50.0)  # logits large enough that points pass the default threshold
    return model


@pytest.fixture(scope="module")
def image():
    rng = np.random.default_rng(3)
    smooth = F.avg_pool2d(torch.from_numpy(rng.random((1, 1, 100, 330), np.float32)), 3, 1, 1)
    return (smooth[0, 0].numpy() * 255).astype(np.uint8)


@pytest.fixture(scope="module")
def frontends(model, tmp_path_factory, monkeypatch_module):
    monkeypatch_module.setenv("YOLOPOINT_WEIGHTS_DIR", str(tmp_path_factory.mktemp("cache")))
    return {backend: YoloPointFrontend(model, KITTI_CLASSES, YoloPointConfig(backend=backend), device="cpu")
            for backend in ["eager", *BACKENDS]}


@pytest.fixture(scope="module")
def monkeypatch_module():
    with pytest.MonkeyPatch.context() as patch:
        yield patch


def test_fused_network_computes_the_same_function_and_leaves_the_original_alone(model, image):
    before = {k: v.clone() for k, v in model.state_dict().items()}
    fused = fuse_batchnorm(model)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    x, _ = preprocess(image, "mono8")
    with torch.inference_mode():
        eager, folded = model(x), fused(x)
    for key in ("semi", "desc"):
        torch.testing.assert_close(folded[key], eager[key], atol=NETWORK_ATOL, rtol=1e-4)
    torch.testing.assert_close(folded["objects"][0], eager["objects"][0], atol=NETWORK_ATOL, rtol=1e-4)


@pytest.mark.parametrize("backend", BACKENDS)
def test_every_backend_gives_eager_outputs_within_tolerance(frontends, image, backend):
    grey, _ = preprocess(image, "mono8")
    for x in (grey, grey.expand(-1, 3, -1, -1).contiguous()):  # a mono8 batch (1 channel) and a bgr8 one
        with torch.inference_mode():
            eager, other = frontends["eager"].model(x), frontends[backend].model(x)
        for key in ("semi", "desc"):
            torch.testing.assert_close(other[key].contiguous(), eager[key], atol=NETWORK_ATOL, rtol=1e-4)
        torch.testing.assert_close(other["objects"][0], eager["objects"][0], atol=NETWORK_ATOL * 10, rtol=1e-4)

    (reference,), (features,) = frontends["eager"].detect([image]), frontends[backend].detect([image])
    assert_same_features(reference, features)


@pytest.mark.parametrize("backend", ["eager", *BACKENDS])
def test_keypoint_part_of_every_backend_gives_the_whole_network_keypoints_and_descriptors(frontends, image,
                                                                                         backend):
    x, _ = preprocess(image, "mono8")
    with torch.inference_mode():
        eager, keypoints = frontends["eager"].model(x), frontends[backend].model.keypoints(x)
    assert set(keypoints) == {"semi", "desc"}
    for key in ("semi", "desc"):
        torch.testing.assert_close(keypoints[key].contiguous(), eager[key], atol=NETWORK_ATOL, rtol=1e-4)

    # The stereo step's call: boxes for the left image, keypoints only for the right one.
    right = image[:, ::-1].copy()
    reference = frontends["eager"].detect([image, right])
    left_features, right_features = frontends[backend].detect([image, right], boxes=[True, False])
    assert_same_features(reference[0], left_features)
    assert_same_features(reference[1], right_features)
    assert len(right_features.boxes) == 0
    np.testing.assert_allclose(left_features.boxes, reference[0].boxes, atol=1e-3)


def assert_same_features(reference, features, keypoints_found=KEYPOINTS_FOUND, descriptor_cosine=DESCRIPTOR_COSINE):
    """Keypoints found again within KEYPOINT_PX, with the reference's descriptors (eager fp32 is the reference)."""
    assert len(reference) >= 20  # the model has enough peaks for the comparison to mean something
    distances = np.linalg.norm(reference.keypoints_px[:, None] - features.keypoints_px[None], axis=2)
    nearest = distances.argmin(axis=1)
    found = distances[np.arange(len(reference)), nearest] <= KEYPOINT_PX
    assert found.mean() >= keypoints_found
    assert abs(len(features) - len(reference)) <= (1 - keypoints_found) * len(reference)
    cosines = np.sum(reference.descriptors[found] * features.descriptors[nearest[found]], axis=1)
    assert cosines.min() >= descriptor_cosine


def assert_near_eager_stereo(frontends, frontend, image):
    """The stereo call (boxes for the left image only) of a reduced-precision backend near eager fp32: 90 % of
    the keypoints within KEYPOINT_PX, descriptor cosines >= 0.99, raw box corners within 2 px."""
    right = image[:, ::-1].copy()
    reference = frontends["eager"].detect([image, right])
    left_features, right_features = frontend.detect([image, right], boxes=[True, False])
    assert_same_features(reference[0], left_features, keypoints_found=0.9, descriptor_cosine=0.99)
    assert_same_features(reference[1], right_features, keypoints_found=0.9, descriptor_cosine=0.99)
    x, _ = preprocess(image, "mono8")
    with torch.inference_mode():
        eager, other = frontends["eager"].model(x), frontend.model(x)
    torch.testing.assert_close(other["objects"][0][..., :4], eager["objects"][0][..., :4], atol=2.0, rtol=0.02)


@pytest.mark.skipif(not openvino_available(), reason="openvino/onnx not installed (the `openvino` extra)")
def test_openvino_bf16_stays_near_the_eager_fp32_reference(model, frontends, image):
    # bfloat16 keeps 8 mantissa bits: on the bundled model and KITTI-size frames 98 % of keypoints were found
    # again within 0.5 px, descriptor cosines >= 0.9995, boxes within 0.4 px (bench/README.md).
    try:
        bf16 = YoloPointFrontend(model, KITTI_CLASSES, YoloPointConfig(backend="openvino_bf16"), device="cpu")
    except ConfigError as error:
        pytest.skip(str(error))  # a CPU without bfloat16 instructions
    assert_near_eager_stereo(frontends, bf16, image)


def test_auto_backend_is_onnx_on_cpu_when_installed_else_fused(model):
    cpu = torch.device("cpu")
    assert default_backend(cpu) == ("onnx" if onnx_available() else "fused")
    assert default_backend(torch.device("cuda")) == "fused"
    assert isinstance(prepare_network(model, "channels_last", cpu), ChannelsLast)
    assert prepare_network(model, "eager", cpu) is model
    assert YoloPointConfig().backend == "auto"


@pytest.mark.skipif(not onnx_available(), reason="onnxruntime/onnx not installed")
def test_onnx_export_is_cached_by_weights_and_handles_other_sizes_batches_and_grey(model, tmp_path):
    network = OnnxNetwork(model, cache_dir=tmp_path)
    x = torch.rand(2, 3, 64, 96)
    with torch.inference_mode():
        network.keypoints(x)
    exported = sorted(tmp_path.glob("*.onnx"))
    assert [p.name.endswith("_keypoints.onnx") for p in exported] == [False, True]  # the whole net, its cut
    assert exported[1].stat().st_size < 0.6 * exported[0].stat().st_size  # no detector neck and head
    with torch.inference_mode():
        network(x[:, :1])  # grey: graphs of its own, exported on first use
    exported = sorted(tmp_path.glob("*.onnx"))
    assert sum("_grey" in p.name for p in exported) == 2
    stamps = [p.stat().st_mtime_ns for p in exported]
    network = OnnxNetwork(model, cache_dir=tmp_path)
    for channels in (3, 1):
        grey = x[:, :1].expand(-1, 3, -1, -1) if channels == 1 else x
        with torch.inference_mode():
            outputs, eager, keypoints = network(x[:, :channels]), model(grey), network.keypoints(x[:, :channels])
        assert outputs["semi"].shape == (2, 65, 8, 12) and outputs["desc"].shape == (2, 64, 8, 12)
        torch.testing.assert_close(outputs["objects"][0], eager["objects"][0], atol=NETWORK_ATOL * 10, rtol=1e-4)
        assert set(keypoints) == {"semi", "desc"}
        for key in ("semi", "desc"):
            torch.testing.assert_close(keypoints[key], eager[key], atol=NETWORK_ATOL, rtol=1e-4)
    assert [p.stat().st_mtime_ns for p in sorted(tmp_path.glob("*.onnx"))] == stamps  # reused, not exported again


@pytest.mark.skipif(not onnx_available(), reason="onnxruntime/onnx not installed")
@pytest.mark.parametrize(("threads", "split_batches"), [(2, True), (4, True), (2, False)])
def test_a_batch_through_onnx_gives_each_image_its_own_run_to_the_bit(model, tmp_path, threads, split_batches):
    """A batch of 3 runs side by side in parts (2 threads: 2 and 1 images on one thread each; 4: 1 image each on
    one thread), or as one batched run: either way each image's outputs are those of that image run alone, and
    the eager network's."""
    network = OnnxNetwork(model, threads=threads, cache_dir=tmp_path, split_batches=split_batches)
    x = torch.rand(3, 1, 64, 96)
    with torch.inference_mode():
        batch, keypoints = network(x), network.keypoints(x)
        alone = [network(x[i:i + 1]) for i in range(len(x))]
        eager = model(x.expand(-1, 3, -1, -1))
    for i, single in enumerate(alone):
        for key in ("semi", "desc"):
            assert torch.equal(batch[key][i], single[key][0]) and torch.equal(keypoints[key][i], single[key][0])
        assert torch.equal(batch["objects"][0][i], single["objects"][0][0])
    for key in ("semi", "desc"):
        torch.testing.assert_close(batch[key], eager[key], atol=NETWORK_ATOL, rtol=1e-4)
    torch.testing.assert_close(batch["objects"][0], eager["objects"][0], atol=NETWORK_ATOL * 10, rtol=1e-4)


def test_a_grey_image_in_one_channel_is_the_same_image_in_three(model):
    grey = torch.rand(2, 1, 64, 96)
    with torch.inference_mode():
        one, three = model(grey), model(grey.expand(-1, 3, -1, -1))
    for key in ("semi", "desc"):
        torch.testing.assert_close(one[key], three[key], atol=NETWORK_ATOL, rtol=1e-4)
    torch.testing.assert_close(one["objects"][0], three["objects"][0], atol=NETWORK_ATOL * 10, rtol=1e-4)


@pytest.mark.skipif(not onnx_available(), reason="onnxruntime/onnx not installed")
def test_an_unwritable_onnx_cache_exports_for_the_process_only(model, tmp_path):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the cache folder should be")
    network = OnnxNetwork(model, cache_dir=blocker / "onnx")
    assert blocker.read_text() == "a file where the cache folder should be"
    x = torch.rand(1, 3, 64, 96)
    with torch.inference_mode():
        outputs, eager = network.keypoints(x), model(x)
    for key in ("semi", "desc"):
        torch.testing.assert_close(outputs[key], eager[key], atol=NETWORK_ATOL, rtol=1e-4)


@pytest.mark.skipif(not onnx_available(), reason="onnxruntime/onnx not installed")
def test_a_runtime_backend_leaves_numpys_blas_one_thread(frontends):
    from threadpoolctl import threadpool_info

    assert frontends["onnx"]  # built: its constructor set the limit for the process
    blas = [pool for pool in threadpool_info() if pool["user_api"] == "blas"]
    assert blas and all(pool["num_threads"] == 1 for pool in blas)


def test_unknown_or_misplaced_backends_are_refused(model):
    with pytest.raises(ConfigError, match="backend"):
        YoloPointConfig(backend="tensorrt")
    with pytest.raises(ConfigError, match="CPU only"):
        prepare_network(model, "onnx", torch.device("cuda"))


def test_cpu_square_max_equals_the_max_pool_definition():
    rng = np.random.default_rng(0)
    scores = torch.from_numpy(rng.random((2, 37, 53), np.float32))
    scores[scores < 0.7] = 0.0
    scores[0, 5:9, 10:30] = float("-inf")
    radius = 4
    k = 2 * radius + 1
    expected = F.max_pool2d(scores[:, None], k, stride=1, padding=radius)[:, 0]
    assert torch.equal(square_max(scores, radius), expected)
    mask = scores > 0.95
    assert torch.equal(square_max(mask, radius), F.max_pool2d(mask[:, None].float(), k, 1, radius)[:, 0] > 0)


@pytest.mark.skipif(not onnx_available(), reason="onnxruntime/onnx not installed")
def test_onnx_frontend_leaves_torch_thread_count_as_it_found_it(frontends, image):
    threads = torch.get_num_threads()
    frontends["onnx"].detect([image, image])
    assert torch.get_num_threads() == threads



@pytest.mark.skipif(not onnx_available(), reason="onnxruntime/onnx not installed")
def test_onnx_int8_stays_near_the_eager_fp32_reference_with_float_heads(model, frontends, image):
    # Measured on this model: all keypoints found again within 0.5 px, descriptor cosines >= 0.99993, raw box
    # corners within 0.5 px. The bundled N on KITTI-size frames: 83-90 % of keypoints within 0.5 px, cosines
    # >= 0.983, box corners moved by a median 0.3-0.65 px (bench/README.md): openvino_bf16's tolerances.
    int8 = YoloPointFrontend(model, KITTI_CLASSES, YoloPointConfig(backend="onnx_int8"), device="cpu")
    assert_near_eager_stereo(frontends, int8, image)

    # What runs is int8 where it should be: every convolution but the heads' last ones has int8 weights.
    import onnx

    (graph,) = [path for path in Path(os.environ["YOLOPOINT_WEIGHTS_DIR"], "onnx").glob("*_int8_*.onnx")
                if not path.stem.endswith("_keypoints")]
    weights = {init.name: init.data_type for init in onnx.load(graph).graph.initializer}
    nodes = {node.output[0]: node for node in onnx.load(graph).graph.node}
    for conv in (node for node in nodes.values() if node.op_type == "Conv"):
        weight = nodes.get(conv.input[1])
        int8_weight = weight is not None and weight.op_type == "DequantizeLinear" and \
            weights[weight.input[0]] == onnx.TensorProto.INT8
        assert int8_weight != any(head in conv.name for head in FLOAT_HEADS), conv.name
    stamp = graph.stat().st_mtime_ns
    OnnxNetwork(model, int8=True)
    assert graph.stat().st_mtime_ns == stamp  # cached: not quantized again


@pytest.mark.skipif(not onnx_available(), reason="onnxruntime/onnx not installed")
def test_shared_initializers_become_conv_biases_the_quantizer_can_read():
    # The exporter's form of equal tensors (an untrained network's zero biases): one initializer, Identity copies.
    import onnx
    import onnxruntime
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    weight = numpy_helper.from_array(rng.standard_normal((4, 4, 3, 3)).astype(np.float32), "weight")
    bias = numpy_helper.from_array(rng.standard_normal(4).astype(np.float32), "bias")
    nodes = [helper.make_node("Identity", ["bias"], ["bias_a"]), helper.make_node("Identity", ["bias"], ["bias_b"]),
             helper.make_node("Conv", ["image", "weight", "bias_a"], ["hidden"], pads=[1, 1, 1, 1]),
             helper.make_node("Conv", ["hidden", "weight", "bias_b"], ["out"], pads=[1, 1, 1, 1])]
    image, out = (helper.make_tensor_value_info(name, TensorProto.FLOAT, [1, 4, 8, 8]) for name in ("image", "out"))
    graph = helper.make_graph(nodes, "shared", [image], [out], [weight, bias])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    x = rng.random((1, 4, 8, 8), np.float32)

    def run(m):
        session = onnxruntime.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"])
        return session.run(None, {"image": x})[0]

    before = run(model)
    inline_shared_initializers(model.graph)
    onnx.checker.check_model(model)
    initializers = {tensor.name for tensor in model.graph.initializer}
    assert [node.op_type for node in model.graph.node] == ["Conv", "Conv"]
    assert all(conv.input[2] in initializers for conv in model.graph.node)
    np.testing.assert_array_equal(run(model), before)
