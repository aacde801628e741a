"""Checkpoints in the official layout load strictly, round-trip exactly, and bad files raise CheckpointError."""

import functools
import http.server
import pickle
import threading

import numpy as np
import pytest
import torch
from official_checkpoint import write_official_checkpoint

from yolopoint_ros.classes import KITTI_CLASSES
from yolopoint_ros.errors import CheckpointError
from yolopoint_ros.model import build_model, load_checkpoint, save_checkpoint
from yolopoint_ros.model.weights import fetch_weights


def _randomise_bn_stats(model):
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 1.5)
    return model


@pytest.fixture(scope="module")
def model_n():
    torch.manual_seed(0)
    return _randomise_bn_stats(build_model("n", len(KITTI_CLASSES))).eval()


@pytest.fixture(scope="module")
def checkpoint_path(tmp_path_factory, model_n):
    path = tmp_path_factory.mktemp("ckpt") / "YOLOPointN_test.pth.tar"
    save_checkpoint(path, model_n, KITTI_CLASSES, epoch=3, global_step=120)
    return path


def test_save_load_round_trip_gives_identical_outputs(model_n, checkpoint_path):
    loaded, info = load_checkpoint(checkpoint_path)
    assert (info.variant, info.num_classes, info.names, info.epoch) == ("n", 7, KITTI_CLASSES, 3)
    x = torch.rand(1, 3, 96, 128)
    with torch.inference_mode():
        a, b = model_n(x), loaded(x)
    assert torch.equal(a["semi"], b["semi"]) and torch.equal(a["desc"], b["desc"])
    assert torch.equal(a["objects"][0], b["objects"][0])


def test_saved_file_has_the_official_layout(checkpoint_path):
    payload = torch.load(checkpoint_path, weights_only=True)
    assert {"model_state_dict", "names", "version", "model_name", "config"} <= payload.keys()
    assert payload["version"] == "n" and payload["config"]["model"]["version"] == "n"
    assert all(k.startswith("model.") for k in payload["model_state_dict"])


def test_official_style_file_with_dontcare_and_training_state(tmp_path, model_n):
    """An official KITTI checkpoint: DontCare is a Detect class but is not shown; metadata may be absent."""
    torch.manual_seed(2)
    model = build_model("n", 8)
    names = [*KITTI_CLASSES, "DontCare"]
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    path = write_official_checkpoint(tmp_path / "YOLOPointN_kitti.pth.tar", model, names, epoch=69,
                                     optimizer_state_dict=optimizer.state_dict(),
                                     fitness=np.float64(0.61))  # numpy scalars occur in official metrics
    _, info = load_checkpoint(path)
    assert info.num_classes == 8 and info.names == KITTI_CLASSES and info.file_names[-1] == "DontCare"
    assert info.epoch == 69 and info.inference is None

    bare = tmp_path / "bare.pth"
    torch.save({"model_state_dict": model_n.state_dict()}, bare)
    _, info = load_checkpoint(bare)
    assert info.variant == "n" and info.num_classes == 7  # inferred from the tensors


def test_missing_file_names_the_path(tmp_path):
    with pytest.raises(CheckpointError, match="nope.pth.tar: checkpoint not found"):
        load_checkpoint(tmp_path / "nope.pth.tar")


def test_truncated_file_is_refused(tmp_path, checkpoint_path):
    cut = tmp_path / "cut.pth.tar"
    cut.write_bytes(checkpoint_path.read_bytes()[:50_000])
    with pytest.raises(CheckpointError, match="cut.pth.tar: not a readable torch checkpoint"):
        load_checkpoint(cut)


def test_wrong_shapes_are_refused(tmp_path, model_n):
    state = model_n.state_dict()
    state["model.Conv2.conv.weight"] = torch.zeros(32, 16, 5, 5)
    path = tmp_path / "wrong.pth.tar"
    torch.save({"model_state_dict": state, "version": "n"}, path)
    with pytest.raises(CheckpointError, match="wrong.pth.tar: state_dict does not fit YOLOPoint-N"):
        load_checkpoint(path)


class _RunsCode:
    def __reduce__(self):
        return (print, ("this would run code",))


def test_file_needing_arbitrary_unpickling_is_refused(tmp_path, model_n):
    path = tmp_path / "evil.pth.tar"
    torch.save({"model_state_dict": model_n.state_dict(), "payload": _RunsCode()}, path, pickle_protocol=2)
    with pytest.raises(CheckpointError, match="evil.pth.tar: refused, the file needs arbitrary unpickling"):
        load_checkpoint(path)
    plain = tmp_path / "plain.pkl"
    plain.write_bytes(pickle.dumps(_RunsCode(), protocol=2))
    with pytest.raises(CheckpointError, match="plain.pkl: refused, the file needs arbitrary unpickling"):
        load_checkpoint(plain)


@pytest.mark.parametrize("content", [bytes(np.random.default_rng(0).integers(0, 256, 4096, np.uint8)),
                                     b"P0: 1 2 3\n" * 20, pickle.dumps([1.0, 2.0])],
                         ids=["random bytes", "text", "a pickle without code"])
def test_corrupt_or_foreign_files_are_not_called_code_running_pickles(tmp_path, content):
    path = tmp_path / "weights.pth.tar"
    path.write_bytes(content)
    with pytest.raises(CheckpointError, match="weights.pth.tar: not a readable torch checkpoint") as refused:
        load_checkpoint(path)
    assert "arbitrary" not in str(refused.value)


def test_not_a_checkpoint_is_refused(tmp_path):
    path = tmp_path / "numbers.pth"
    torch.save({"a": 1}, path)
    with pytest.raises(CheckpointError, match="numbers.pth: no YOLOPoint state_dict inside"):
        load_checkpoint(path)


@pytest.fixture
def http_server(tmp_path):
    """A file server on 127.0.0.1 only, serving tmp_path/www."""
    root = tmp_path / "www"
    root.mkdir()
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(root))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield root, f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


def test_fetch_weights_downloads_verifies_and_caches(http_server, checkpoint_path, tmp_path):
    root, base = http_server
    (root / "w.pth.tar").write_bytes(checkpoint_path.read_bytes())
    cache = tmp_path / "cache"
    path = fetch_weights("YOLOPointN_test", url=f"{base}/w.pth.tar", cache_dir=cache)
    assert path == cache / "YOLOPointN_test.pth.tar" and path.read_bytes() == checkpoint_path.read_bytes()
    (root / "w.pth.tar").unlink()  # a second call is served from the cache
    assert fetch_weights("YOLOPointN_test", url=f"{base}/w.pth.tar", cache_dir=cache) == path


def test_fetch_weights_leaves_nothing_on_bad_download(http_server, checkpoint_path, tmp_path):
    root, base = http_server
    (root / "bad.pth.tar").write_bytes(checkpoint_path.read_bytes()[:1000])
    cache = tmp_path / "cache"
    with pytest.raises(CheckpointError, match="not a readable torch checkpoint"):
        fetch_weights("bad", url=f"{base}/bad.pth.tar", cache_dir=cache)
    with pytest.raises(CheckpointError, match="sha256"):
        fetch_weights("bad", url=f"{base}/bad.pth.tar", cache_dir=cache, sha256="0" * 64)
    with pytest.raises(CheckpointError, match="download failed"):
        fetch_weights("missing", url=f"{base}/missing.pth.tar", cache_dir=cache)
    assert list(cache.iterdir()) == []


def test_unknown_official_name_lists_the_choices():
    with pytest.raises(CheckpointError, match="YOLOPointN_kitti"):
        fetch_weights("YOLOPointX")


def test_weights_tool_describes_a_file_and_reports_bad_ones(checkpoint_path, tmp_path, capsys):
    from yolopoint_ros.tools.yolopoint_weights import main

    assert main(["info", str(checkpoint_path)]) == 0
    out = capsys.readouterr().out
    assert "YOLOPoint-N, 1,879,820 parameters, descriptor 64" in out and "'Pedestrian'" in out
    assert main(["info", str(tmp_path / "missing.pth.tar")]) == 2
    assert "missing.pth.tar: checkpoint not found" in capsys.readouterr().err
    assert main(["list"]) == 0 and "YOLOPointS_kitti" in capsys.readouterr().out


def test_weights_tool_strips_the_optimizer_state_and_keeps_the_network(tmp_path, capsys):
    from yolopoint_ros.tools.yolopoint_weights import main

    trained = tmp_path / "trained.pth.tar"
    model_n = build_model("n", len(KITTI_CLASSES))
    optimizer = torch.optim.Adam(model_n.parameters())
    out = model_n.train()(torch.rand(1, 3, 64, 64))
    (out["semi"].sum() + out["desc"].sum() + sum(level.sum() for level in out["objects"])).backward()
    optimizer.step()  # Adam now holds two moments per parameter
    model_n.eval()
    save_checkpoint(trained, model_n, list(KITTI_CLASSES), epoch=3, global_step=120,
                    optimizer_state_dict=optimizer.state_dict())
    assert main(["strip", str(trained), str(tmp_path / "small.pth.tar")]) == 0
    assert "YOLOPoint-N" in capsys.readouterr().out
    small, info = load_checkpoint(tmp_path / "small.pth.tar")
    assert info.epoch == 3 and info.extra["global_step"] == 120 and info.names == KITTI_CLASSES
    assert "optimizer_state_dict" not in torch.load(tmp_path / "small.pth.tar", weights_only=True)
    assert (tmp_path / "small.pth.tar").stat().st_size < 0.5 * trained.stat().st_size
    reference, _ = load_checkpoint(trained)
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        assert torch.equal(small(x)["semi"], reference(x)["semi"])
