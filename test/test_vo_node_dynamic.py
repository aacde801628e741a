"""Through the node, keypoints inside the model's dynamic-class boxes never reach ~/keypoints.

The network is a real YOLOPoint-N whose heads are set (not trained) so that on the test scene it finds
keypoints and predicts two `Car` boxes: a keypoint head with sharpened logits, and a P5 objectness that
fires on the two P4 cells where one channel of the neck is strongest.
"""

import numpy as np
import pytest
import torch
from test_vo_node import VoNodeProcess, render, wait_for

from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.features.preprocess import preprocess
from yolopoint_ros.features.yolopoint import YoloPointFrontend
from yolopoint_ros.features.yolopoint_config import PACKAGE_SETTINGS, YoloPointConfig
from yolopoint_ros.model import build_model, save_checkpoint
from yolopoint_ros.ros.conversions import pointcloud2_to_structured
from yolopoint_ros.vo.dynamic_filter import keypoints_in_boxes

CAR = KITTI_CLASSES.index("Car")
MARGIN_PX = 5.0  # box_margin_px of config/vo.yaml
LOGIT_STD = 3.0
ANCHOR = 2  # P4's tall anchor (59×119 px): a box holds a few dozen keypoints


def crafted_model(image: np.ndarray, boxes_wanted: int = 2):
    torch.manual_seed(0)
    model = build_model("n", len(KITTI_CLASSES)).eval()
    net, detect = model.model, model.model.Detect
    captured = {}
    hook = detect.register_forward_pre_hook(lambda _, args: captured.update(p4=args[0][1][0].clone()))
    with torch.inference_mode():
        semi = net(preprocess(image, "mono8")[0])["semi"]
    hook.remove()
    # The P4 channel that varies most over the image, relative to its size (random-init activations are tiny).
    p4 = captured["p4"].flatten(1)
    channel = int((p4.std(1) / (p4.abs().mean(1) + 1e-12)).argmax())
    last_in, first_out = p4[channel].topk(boxes_wanted + 1).values[-2:].tolist()
    threshold, gap = (last_in + first_out) / 2, last_in - first_out
    with torch.no_grad():
        net.ConvDet.weight *= LOGIT_STD / semi.std()  # sharp cell logits: many points pass the 0.12 threshold
        for level in detect.m:
            level.weight.view(detect.num_anchors, detect.num_outputs, -1)[:, 4:] = 0.0
            rows = level.bias.view(detect.num_anchors, -1)
            rows[:, 4] = -30.0  # no objects ...
            rows[:, 5:] = -10.0
        weight = detect.m[1].weight.view(detect.num_anchors, detect.num_outputs, -1)
        bias = detect.m[1].bias.view(detect.num_anchors, -1)
        weight[ANCHOR, 4, channel] = 40.0 / gap  # ... except the cells above the threshold: logit >= +20 there
        bias[ANCHOR, 4] = -40.0 / gap * threshold
        bias[ANCHOR, 5 + CAR] = 10.0
    return model


def test_keypoints_inside_dynamic_boxes_are_absent_from_the_published_keypoints(tmp_path):
    rclpy = pytest.importorskip("rclpy")
    from rclpy.executors import SingleThreadedExecutor

    image = render(0.0, 0.0)
    model = crafted_model(image)
    weights = tmp_path / "yolopoint_n_crafted.pth.tar"
    save_checkpoint(weights, model, KITTI_CLASSES, inference=PACKAGE_SETTINGS)  # the node's settings are `offline`'s
    offline = YoloPointFrontend(model, KITTI_CLASSES, YoloPointConfig(backend="eager"), device="cpu").detect([image])[0]
    assert len(offline.boxes) >= 1 and set(offline.boxes[:, 5].astype(int)) == {CAR}
    inside_offline = keypoints_in_boxes(offline.keypoints_px, offline.boxes, MARGIN_PX)
    assert inside_offline.sum() >= 10 and (~inside_offline).sum() >= 10  # the filter has work to do

    rclpy.init()
    client = rclpy.create_node("dynamic_filter_test_client")
    executor = SingleThreadedExecutor()
    executor.add_node(client)
    node = VoNodeProcess(client, "dynamic", tmp_path / "node.log",
                         ["frontend:=yolopoint", f"weights:={weights}", "device:=cpu", "mode:=mono",
                          "yolopoint.backend:=eager"])
    try:
        wait_for(lambda: executor.spin_once(timeout_sec=0.1) or
                 (node.publishers["image"].get_subscription_count() > 0
                  and client.count_publishers(node.topic("odometry")) > 0), what="the node to connect", timeout_s=60)
        stamp = 1_000_000_000
        node.send(stamp, 0.0, stereo=False)
        wait_for(lambda: executor.spin_once(timeout_sec=0.1) or
                 (node.outputs_for("keypoints", stamp) and node.outputs_for("detections", stamp)),
                 what=f"outputs (log: {node.log_text()[-2000:]})", timeout_s=60)
        keypoints = pointcloud2_to_structured(node.outputs_for("keypoints", stamp)[0])
        detections = pointcloud2_to_structured(node.outputs_for("detections", stamp)[0])
        assert len(detections) == len(offline.boxes) and np.all(detections["class_id"] == CAR)
        assert np.all(detections["dynamic"] == 1)
        boxes = np.stack([detections[k] for k in ("x_min", "y_min", "x_max", "y_max", "score")] +
                         [detections["class_id"].astype(np.float32)], axis=1)
        published = np.stack([keypoints["u"], keypoints["v"]], axis=1)
        assert len(published) > 0
        assert not keypoints_in_boxes(published, boxes, MARGIN_PX).any()
        # Everything outside the boxes is kept: the node ran the same (eager) network as `offline`.
        assert len(published) == int((~inside_offline).sum())
    finally:
        assert node.stop() == 0, node.log_text()[-3000:]
        client.destroy_node()
        rclpy.shutdown()
