"""For the tests on real synthetic frames: a kitti_synth world rendered into a folder, and the VO run over it."""

from __future__ import annotations

from pathlib import Path

from yolopoint_ros.data.kitti import KittiSequence
from yolopoint_ros.features.base import Frontend
from yolopoint_ros.tools import kitti_synth
from yolopoint_ros.tools.vo_offline import kitti_frame
from yolopoint_ros.vo.config import VOConfig
from yolopoint_ros.vo.odometry import VisualOdometry
from yolopoint_ros.vo.types import FrameResult


def render(root: Path, scenario: str, seed: int, frames: int, *options: str) -> KittiSequence:
    """`kitti_synth ROOT --frames F --seed S --scenario X [options]`, then its sequence 00."""
    assert kitti_synth.main([str(root), "--frames", str(frames), "--seed", str(seed), "--scenario", scenario,
                             *options]) == 0
    return KittiSequence(root / "sequences" / "00")


def run_vo(sequence: KittiSequence, frontend: Frontend, **config) -> list[FrameResult]:
    """VisualOdometry with VOConfig(**config) over every frame of the sequence, in order."""
    vo = VisualOdometry(frontend, sequence.camera, VOConfig(**config))
    return [vo.process(kitti_frame(sequence, i)) for i in range(len(sequence))]
