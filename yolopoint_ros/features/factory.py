"""make_frontend: a Frontend from its name ('orb' | 'sift' | 'yolopoint'), for the tools and the node."""

from __future__ import annotations

import os
from collections.abc import Mapping

from yolopoint_ros.errors import ConfigError
from yolopoint_ros.features.base import Frontend

FRONTENDS = ("orb", "sift", "yolopoint")
DEFAULT_FRONTEND = "yolopoint"


def make_frontend(name: str, weights: str | os.PathLike | None = None, device: str = "auto",
                  num_features: int = 2000, yolopoint_settings: Mapping[str, object] | None = None) -> Frontend:
    """The named frontend. 'yolopoint' loads `weights` (None or empty: the bundled model) with the settings they
    carry (features/yolopoint_config.py, weights_config) and `yolopoint_settings` (YoloPointConfig overrides) on
    top; the classical ones take num_features."""
    if name == "orb":
        from yolopoint_ros.features.classical import OrbFrontend

        return OrbFrontend(num_features=num_features)
    if name == "sift":
        from yolopoint_ros.features.classical import SiftFrontend

        return SiftFrontend(num_features=num_features)
    if name == "yolopoint":
        # Imported here so the classical frontends work without loading torch.
        from yolopoint_ros.features.yolopoint import YoloPointFrontend
        from yolopoint_ros.model.weights import resolve_weights

        return YoloPointFrontend.from_weights(resolve_weights(weights), device=device, settings=yolopoint_settings)
    raise ConfigError(f"unknown frontend {name!r}: use one of {', '.join(FRONTENDS)}")
