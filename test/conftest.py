"""Shared test set-up: DDS on loopback with a per-run domain id, a throw-away weights cache, 2 torch threads."""

import atexit
import os
import random
import shutil
import tempfile

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(random.Random(os.getpid()).randint(1, 100)))
# Weights and ONNX exports of the tests' random networks go to a throw-away cache, not the user's.
os.environ["YOLOPOINT_WEIGHTS_DIR"] = tempfile.mkdtemp(prefix="yolopoint_test_cache_")
atexit.register(shutil.rmtree, os.environ["YOLOPOINT_WEIGHTS_DIR"], True)

import torch  # noqa: E402

torch.set_num_threads(2)
