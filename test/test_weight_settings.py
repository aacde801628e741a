"""The keypoint settings follow the weights: an official checkpoint gets the official inference values, ours the
values its `inference` entry carries (the bundled model its own), and explicit settings always win."""

import numpy as np
import pytest
import torch
from official_checkpoint import write_official_checkpoint

from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.errors import CheckpointError, ConfigError
from yolopoint_ros.features.factory import make_frontend
from yolopoint_ros.features.yolopoint import YoloPointFrontend
from yolopoint_ros.features.yolopoint_config import PACKAGE_SETTINGS, YoloPointConfig
from yolopoint_ros.model import build_model, load_checkpoint
from yolopoint_ros.model.weights import BUNDLED_WEIGHTS
from yolopoint_ros.tools.yolopoint_weights import main as weights_tool

OFFICIAL = {"detection_threshold": 0.12, "nms_radius": 8, "conf_thres_box": 0.4}  # configs/kitti_inference.yaml
EAGER = {"backend": "eager"}  # no ONNX export: not a setting that follows the weights


def settings_of(frontend: YoloPointFrontend) -> dict:
    return {name: getattr(frontend.config, name) for name in frontend.settings_origin}


@pytest.fixture(scope="module")
def official(tmp_path_factory):
    """A random YOLOPoint-N in the official layout (its training config says 0.015 / NMS 4, not for inference)."""
    torch.manual_seed(0)
    return write_official_checkpoint(tmp_path_factory.mktemp("official") / "YOLOPointN_kitti.pth.tar",
                                     build_model("n", len(KITTI_CLASSES)).eval(), KITTI_CLASSES, epoch=69)


def textured(height: int, width: int) -> np.ndarray:
    return np.random.default_rng(3).integers(0, 256, (height, width), dtype=np.uint8)


def test_an_official_checkpoint_gets_the_official_inference_values(official):
    frontend = make_frontend("yolopoint", official, device="cpu", yolopoint_settings=EAGER)
    assert settings_of(frontend) == OFFICIAL
    assert set(frontend.settings_origin.values()) == {"official defaults"}
    assert frontend.config.remove_borders == YoloPointConfig().remove_borders  # the others are the package's
    # A random network's heatmap is flat near 1/65: nothing passes 0.12, which is the setting at work.
    assert len(frontend.detect([textured(96, 128)])[0]) == 0


def test_explicit_settings_win_over_the_weights(official):
    frontend = make_frontend("yolopoint", official, device="cpu",
                             yolopoint_settings={**EAGER, "detection_threshold": 0.0, "nms_radius": 2})
    assert settings_of(frontend) == {**OFFICIAL, "detection_threshold": 0.0, "nms_radius": 2}
    assert frontend.settings_origin == {"detection_threshold": "explicit", "nms_radius": "explicit",
                                        "conf_thres_box": "official defaults"}
    assert len(frontend.detect([textured(96, 128)])[0]) > 100
    with pytest.raises(ConfigError, match=r"YoloPointConfig.nms_radius=-1 is out of range"):
        make_frontend("yolopoint", official, device="cpu", yolopoint_settings={**EAGER, "nms_radius": -1})


def test_the_bundled_model_carries_its_own_settings():
    assert load_checkpoint(BUNDLED_WEIGHTS)[1].inference == PACKAGE_SETTINGS == {
        "detection_threshold": 0.005, "nms_radius": 4, "conf_thres_box": 0.4}
    frontend = make_frontend("yolopoint", device="cpu", yolopoint_settings={**EAGER, "conf_thres_box": 0.3})
    assert settings_of(frontend) == {"detection_threshold": 0.005, "nms_radius": 4, "conf_thres_box": 0.3}
    assert frontend.settings_origin == {"detection_threshold": "weights", "nms_radius": "weights",
                                        "conf_thres_box": "explicit"}


def test_strip_keeps_the_settings_or_writes_the_given_ones(official, tmp_path, capsys):
    assert weights_tool(["strip", str(official), str(tmp_path / "same.pth.tar")]) == 0
    assert load_checkpoint(tmp_path / "same.pth.tar")[1].inference is None  # still an official one: 0.12 / 8
    assert weights_tool(["strip", str(official), str(tmp_path / "nms4.pth.tar"), "--yolopoint", "nms_radius=4"]) == 0
    assert "nms_radius 4 (weights)" in capsys.readouterr().out
    assert load_checkpoint(tmp_path / "nms4.pth.tar")[1].inference == {**OFFICIAL, "nms_radius": 4}
    assert settings_of(make_frontend("yolopoint", tmp_path / "nms4.pth.tar", device="cpu",
                                     yolopoint_settings=EAGER)) == {**OFFICIAL, "nms_radius": 4}
    assert weights_tool(["info", str(official)]) == 0
    assert "inference settings detection_threshold 0.12 (official defaults)" in capsys.readouterr().out
    assert weights_tool(["strip", str(official), str(tmp_path / "no.pth.tar"), "--yolopoint", "backend=onnx"]) == 2
    assert "--yolopoint backend: a checkpoint carries only detection_threshold" in capsys.readouterr().err
    assert not (tmp_path / "no.pth.tar").exists()


@pytest.mark.parametrize(("inference", "message"), [
    ({"nms_radius": 4.5}, "YoloPointConfig.nms_radius=4.5 is out of range"),
    ({"backend": "onnx"}, "backend cannot follow the weights"),
    (0.12, "its 'inference' entry is a float, not a dict"),
])
def test_a_bad_inference_entry_is_refused_naming_the_file(tmp_path, inference, message):
    path = write_official_checkpoint(tmp_path / "bad.pth.tar", build_model("n", 1), ["Car"], inference=inference)
    with pytest.raises(CheckpointError, match=message) as refused:
        make_frontend("yolopoint", path, device="cpu", yolopoint_settings=EAGER)
    assert str(refused.value).startswith(f"{path}: ") and "\n" not in str(refused.value)
