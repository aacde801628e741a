"""For the tests on real synthetic frames: a kitti_synth world rendered into a folder."""

from __future__ import annotations

from pathlib import Path

from yolopoint_ros.data.kitti import KittiSequence
from yolopoint_ros.tools import kitti_synth


def render(root: Path, scenario: str, seed: int, frames: int, *options: str) -> KittiSequence:
    """`kitti_synth ROOT --frames F --seed S --scenario X [options]`, then its sequence 00."""
    assert kitti_synth.main([str(root), "--frames", str(frames), "--seed", str(seed), "--scenario", scenario,
                             *options]) == 0
    return KittiSequence(root / "sequences" / "00")
