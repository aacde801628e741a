"""YoloPointFrontend end to end on a real (randomly initialised) YOLOPoint-N, and its input checks."""

import numpy as np
import pytest
import torch

from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.errors import ConfigError, InputError
from yolopoint_ros.features.postprocess import sample_descriptors
from yolopoint_ros.features.preprocess import preprocess, preprocess_batch
from yolopoint_ros.features.yolopoint import YoloPointFrontend
from yolopoint_ros.features.yolopoint_config import WEIGHT_SETTINGS, YoloPointConfig
from yolopoint_ros.model import build_model, save_checkpoint

# A random network's heatmap is nearly flat at 1/65 and its boxes score ~0.002: thresholds low enough
# that such a network still yields points and boxes, so shapes and mappings are exercised.
RANDOM_NET = YoloPointConfig(detection_threshold=0.0, nms_radius=4, conf_thres_box=0.0005)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return build_model("n")


@pytest.fixture(scope="module")
def frontend(model):
    return YoloPointFrontend(model, KITTI_CLASSES, RANDOM_NET, device="cpu")


def textured(height, width, seed, channels=3):
    rng = np.random.default_rng(seed)
    shape = (height, width, channels) if channels > 1 else (height, width)
    return rng.integers(0, 256, shape, dtype=np.uint8)


def detect_counting_passes(frontend, images, boxes=None):
    """frontend.detect(images, boxes) and the input shape of every whole-network forward pass it made."""
    passes = []
    hook = frontend.model.register_forward_hook(lambda module, inputs, output: passes.append(inputs[0].shape))
    try:
        return frontend.detect(images, boxes), passes
    finally:
        hook.remove()


def test_right_image_without_boxes_goes_through_the_keypoint_part_only(frontend):
    left, right = textured(150, 170, 1), textured(150, 170, 2)
    (whole_left, whole_right), _ = detect_counting_passes(frontend, [left, right])
    (with_boxes, without_boxes), passes = detect_counting_passes(frontend, [left, right], boxes=[True, False])
    assert passes == [torch.Size([1, 3, 128, 160])]  # the whole network ran on the left image alone
    assert len(whole_right.boxes) > 0 and len(without_boxes.boxes) == 0
    np.testing.assert_allclose(with_boxes.boxes, whole_left.boxes, atol=1e-3)
    for alone, together in ((with_boxes, whole_left), (without_boxes, whole_right)):
        np.testing.assert_array_equal(alone.keypoints_px, together.keypoints_px)
        np.testing.assert_allclose(alone.descriptors, together.descriptors, atol=1e-5)
    with pytest.raises(ConfigError, match="one flag per image"):
        frontend.detect([left, right], boxes=[True])


def test_stereo_pair_goes_through_one_forward_pass(frontend):
    (left, right), passes = detect_counting_passes(frontend, [textured(150, 170, 1), textured(150, 170, 2)])
    assert passes == [torch.Size([2, 3, 128, 160])]
    for features in (left, right):
        assert len(features) > 20 and features.descriptor_dim == 64 and not features.binary
        assert features.keypoints_px.dtype == np.float32 and features.descriptors.dtype == np.float32
        np.testing.assert_allclose(np.linalg.norm(features.descriptors, axis=1), 1.0, atol=1e-5)
        # centre crop of 150×170 starts at (x 5, y 11); border 4 is measured inside the crop
        assert features.keypoints_px[:, 0].min() >= 5 + 4 and features.keypoints_px[:, 0].max() < 5 + 160 - 4
        assert features.keypoints_px[:, 1].min() >= 11 + 4 and features.keypoints_px[:, 1].max() < 11 + 128 - 4
        boxes = features.boxes
        assert len(boxes) > 0 and boxes.shape[1] == 6
        assert boxes[:, [0, 2]].min() >= 0 and boxes[:, [0, 2]].max() <= 170
        assert boxes[:, [1, 3]].min() >= 0 and boxes[:, [1, 3]].max() <= 150
        assert set(boxes[:, 5].astype(int)) <= set(range(len(KITTI_CLASSES)))
    assert not np.array_equal(left.keypoints_px, right.keypoints_px)


def test_batched_and_single_calls_agree(frontend):
    left, right = textured(128, 160, 3), textured(128, 160, 4)
    pair = frontend.detect([left, right])
    alone = frontend.detect([right])[0]
    np.testing.assert_array_equal(pair[1].keypoints_px, alone.keypoints_px)
    np.testing.assert_allclose(pair[1].descriptors, alone.descriptors, atol=1e-5)


def test_mono_equals_its_grey_bgr_copy_and_rgb_is_reordered(frontend):
    grey = textured(128, 160, 5, channels=1)
    (mono, bgr), passes = detect_counting_passes(frontend, [grey, np.repeat(grey[:, :, None], 3, axis=2)])
    assert len(passes) == 1  # a mono and a colour image of one size still share the pass
    np.testing.assert_array_equal(mono.keypoints_px, bgr.keypoints_px)
    colour = textured(128, 160, 6)
    from_rgb, _ = preprocess(colour[:, :, ::-1], "rgb8")
    from_bgr, _ = preprocess(colour, "bgr8")
    assert torch.equal(from_rgb, from_bgr)


def test_the_input_holds_each_pixel_over_255_in_the_crop_and_zeros_in_the_padding():
    # 150×170 is no multiple of 32: the crop keeps 128×160 from offset (x 5, y 11), the pad adds 10×22.
    colour, grey = textured(150, 170, 9), textured(150, 170, 10, channels=1)
    expected_colour = torch.from_numpy(colour.transpose(2, 0, 1).astype(np.float32) / np.float32(255.0))
    expected_grey = torch.from_numpy(grey.astype(np.float32)[None] / np.float32(255.0))
    cropped, _ = preprocess_batch([colour, grey], ["bgr8", "mono8"], "crop")
    assert torch.equal(cropped[0], expected_colour[:, 11:139, 5:165])
    assert torch.equal(cropped[1], expected_grey.expand(3, -1, -1)[:, 11:139, 5:165])
    padded, _ = preprocess_batch([grey, grey], ["mono8", "mono8"], "pad")
    assert padded.shape == (2, 1, 160, 192) and torch.equal(padded[1, :, :150, :170], expected_grey)
    assert not padded[:, :, 150:].any() and not padded[:, :, :, 170:].any()


def test_a_grey_pair_goes_through_the_network_in_one_channel_with_the_features_of_its_colour_copy(frontend):
    pair = [textured(128, 160, seed, channels=1) for seed in (7, 8)]
    grey, passes = detect_counting_passes(frontend, pair)
    assert passes == [torch.Size([2, 1, 128, 160])]  # Conv1's kernel summed over the 3 channels, not the image copied
    colour = frontend.detect([np.repeat(image[:, :, None], 3, axis=2) for image in pair])
    for one, three in zip(grey, colour, strict=True):
        # The same keypoints; the summed kernel moves the scores' last bits, so two of (almost) equal score may
        # swap places in the score order (seen on an AMD EPYC with AVX2): compared in position order.
        a, b = (np.lexsort(features.keypoints_px.T[::-1]) for features in (one, three))
        np.testing.assert_array_equal(one.keypoints_px[a], three.keypoints_px[b])
        np.testing.assert_allclose(one.scores[a], three.scores[b], atol=1e-5)
        np.testing.assert_allclose(one.descriptors[a], three.descriptors[b], atol=1e-5)
        np.testing.assert_allclose(one.boxes, three.boxes, atol=1e-3)


def test_sub_pixel_keypoints_keep_their_peaks_and_take_the_descriptors_there(model, frontend):
    image = textured(128, 160, 12)
    integer, = frontend.detect([image])
    refined_frontend = YoloPointFrontend(model, KITTI_CLASSES, RANDOM_NET.merged({"subpixel": True}),
                                         device="cpu")
    refined, = refined_frontend.detect([image])
    shift = refined.keypoints_px - integer.keypoints_px
    assert np.abs(shift).max() <= 0.5 and np.abs(shift).max() > 0.1  # the same peaks, in the same order, moved
    np.testing.assert_array_equal(refined.scores, integer.scores)
    x, transform = preprocess(image, "bgr8")
    with torch.inference_mode():
        dense = model.eval()(x)["desc"][0]
    input_px = torch.from_numpy(refined.keypoints_px) - torch.tensor([transform.offset_x, transform.offset_y])
    np.testing.assert_allclose(refined.descriptors, sample_descriptors(input_px, dense).numpy(), atol=1e-5)
    assert np.abs(refined.descriptors - integer.descriptors).max() > 1e-3


def test_images_of_two_sizes_in_one_call(frontend):
    small, large = frontend.detect([textured(96, 128, 7), textured(160, 192, 8)])
    assert small.keypoints_px[:, 0].max() < 128 and large.keypoints_px[:, 0].max() > 128


def test_pad_mode_keeps_points_inside_the_image(model):
    padded = YoloPointFrontend(model, KITTI_CLASSES, RANDOM_NET.merged({"resize_mode": "pad"}), device="cpu")
    features, = padded.detect([textured(100, 130, 9)])
    assert len(features) > 20
    assert features.keypoints_px.min() >= 4
    assert features.keypoints_px[:, 0].max() < 130 - 4 and features.keypoints_px[:, 1].max() < 100 - 4


def test_from_weights_drops_dont_care(tmp_path):
    torch.manual_seed(1)
    names = (*KITTI_CLASSES, "DontCare")
    save_checkpoint(tmp_path / "kitti.pth.tar", build_model("n", num_classes=len(names)), names)
    loaded = YoloPointFrontend.from_weights(tmp_path / "kitti.pth.tar", device="cpu",
                                            settings={name: getattr(RANDOM_NET, name) for name in WEIGHT_SETTINGS})
    assert loaded.name == "yolopoint" and loaded.class_names == KITTI_CLASSES and loaded.descriptor_dim == 64
    features, = loaded.detect([textured(128, 160, 10)])
    assert len(features.boxes) > 0 and features.boxes[:, 5].max() < len(KITTI_CLASSES)


def test_official_inference_thresholds_give_a_random_network_no_points(model):
    """Its heatmap is flat near 1/65 and its boxes score near 0.5²: nothing passes 0.12 and 0.4 (empty outputs)."""
    official = YoloPointConfig(detection_threshold=0.12, nms_radius=8)
    features, = YoloPointFrontend(model, KITTI_CLASSES, official, device="cpu").detect([textured(64, 96, 11)])
    assert features.keypoints_px.shape == (0, 2) and features.descriptors.shape == (0, 64)
    assert features.boxes.shape == (0, 6)


@pytest.mark.parametrize(("image", "message"), [
    (np.zeros((20, 200, 3), np.uint8), "200×20 .* smaller than"),
    (np.zeros((128, 160, 3), np.float32), "dtype float32"),
    (np.zeros((128, 160, 4), np.uint8), r"shape \(128, 160, 4\)"),
    (np.zeros((0, 0), np.uint8), "smaller than"),
    ("not an image", "numpy array"),
])
def test_bad_images_are_refused_with_the_reason(frontend, image, message):
    with pytest.raises(InputError, match=message):
        frontend.detect([image])


def test_bad_setup_is_refused(model):
    with pytest.raises(ConfigError, match="class names"):
        YoloPointFrontend(model, ("Car",), device="cpu")
    with pytest.raises(ConfigError, match="device"):
        YoloPointFrontend(model, KITTI_CLASSES, device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="CUDA is not available"):
            YoloPointFrontend(model, KITTI_CLASSES, device="cuda")


def test_fp16_is_ignored_on_cpu(model):
    frontend = YoloPointFrontend(model, KITTI_CLASSES, RANDOM_NET.merged({"fp16": True}), device="cpu")
    features, = frontend.detect([textured(64, 96, 12)])
    assert not frontend.half and next(frontend.model.parameters()).dtype == torch.float32 and len(features) > 0
