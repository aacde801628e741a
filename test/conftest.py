"""Shared test set-up: DDS on loopback with a per-run domain id, a throw-away weights cache, 2 torch threads; the
bundled YOLOPoint-N frontend for the tests on real frames."""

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

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(2)


@pytest.fixture
def one_thread():
    """One torch thread for the test, as torchrun gives each of its processes (and 2 threads on this shared 2-core
    machine ran a training step 2-3x slower than one)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def bundled_frontend():
    """The bundled YOLOPoint-N frontend on the CPU, as `vo_offline` and the node build it by default."""
    from yolopoint_ros.features.factory import make_frontend

    return make_frontend("yolopoint", device="cpu")

