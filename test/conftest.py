"""Shared test set-up: DDS on loopback with a per-run domain id, small thread pools for 2-core machines."""

import os
import random

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(random.Random(os.getpid()).randint(1, 100)))

import torch  # noqa: E402

torch.set_num_threads(2)
