"""`yolopoint_train` under torchrun on CPU (gloo): two processes train what one process trains with the same global
batch and seed, rank 0 alone writes, --resume restores every rank, a killed rank ends the run, export splits."""

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from yolopoint_ros.model import build_model, load_checkpoint
from yolopoint_ros.tools.yolopoint_train import main

TINY = ["--img-size", "64x96", "--device", "cpu", "--log-every", "1000"]


def _torchrun(nproc: int, *args: str, **popen) -> subprocess.Popen:
    """`torchrun --standalone` (a free port: other test runs may train at the same time) of yolopoint_train."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node",
                             str(nproc), "-m", "yolopoint_ros.tools.yolopoint_train", *args],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **popen)


def _finish(process: subprocess.Popen, timeout_s: float = 120) -> str:
    try:
        output, _ = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        _kill(process)
        output, _ = process.communicate()
        raise AssertionError(f"torchrun still running after {timeout_s} s:\n{output[-3000:]}") from None
    assert process.returncode == 0, output[-3000:]
    return output


def _kill(launcher: subprocess.Popen) -> None:
    """SIGKILL torchrun and its workers (they run in sessions of their own and outlive a killed launcher)."""
    workers: list[int] = []
    with contextlib.suppress(FileNotFoundError):  # the launcher may be exiting
        workers = _children(launcher.pid)
    for pid in [*workers, launcher.pid]:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def _parameters(path: Path) -> dict[str, torch.Tensor]:
    state = torch.load(path, weights_only=True)["model_state_dict"]
    return {name: state[name] for name, _ in build_model("n", 7).named_parameters()}


def test_two_gloo_processes_train_the_parameters_of_one_process_with_the_same_global_batch(tmp_path, one_thread):
    # BatchNorm: each process normalises its micro-batch with that micro-batch's statistics (no SyncBatchNorm on
    # CPU), so the single process has to see the same groups: --batch 4 --micro-batch 2 (two accumulated passes
    # of 2 images) against 2 processes of 2 images each, the same 4 images per step in the same halves.
    one, two = tmp_path / "one", tmp_path / "two"
    settings = ["--batch", "4", "--checkpoint-every", "100", *TINY]
    assert main(["shapes", str(one), "--steps", "3", "--micro-batch", "2", *settings]) == 0
    # Two processes, stopped after step 2 and resumed on both ranks for step 3.
    _finish(_torchrun(2, "shapes", str(two), "--steps", "2", *settings))
    output = _finish(_torchrun(2, "shapes", str(two), "--steps", "3", "--resume", *settings))
    assert output.count("yolopoint_train: step 3") == 1  # rank 0 alone reports

    ours, reference = _parameters(two / "last.pth.tar"), _parameters(one / "last.pth.tar")
    start = _parameters_at_init()
    assert max((reference[k] - start[k]).abs().max() for k in start) > 1e-3  # training moved them
    assert max((ours[k] - reference[k]).abs().max() for k in reference) < 1e-5
    assert sorted(p.name for p in two.iterdir()) == sorted(p.name for p in one.iterdir()) == \
        ["best.pth.tar", "last.pth.tar", "log.csv", "loss_curves.png"]  # one checkpoint of each, no leftovers
    assert (two / "log.csv").read_text().count("\n") == 4  # header + one row per step, not one per rank
    payload = torch.load(two / "last.pth.tar", weights_only=True)
    assert payload["global_step"] == 3 and len(payload["rank_rng_states"]) == 2


def _parameters_at_init() -> dict[str, torch.Tensor]:
    torch.manual_seed(0)  # what main() does before building the network
    return dict(build_model("n", 7).named_parameters())


def _children(pid: int) -> list[int]:
    if not Path(f"/proc/{pid}/task").is_dir():
        return []
    return [int(c) for task in os.listdir(f"/proc/{pid}/task")
            for c in Path(f"/proc/{pid}/task/{task}/children").read_text().split()]


def _rank(pid: int) -> str | None:
    environ = Path(f"/proc/{pid}/environ").read_bytes().decode(errors="replace").split("\0")
    return dict(kv.split("=", 1) for kv in environ if "=" in kv).get("RANK")


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="finds the rank's process in /proc (Linux)")
def test_a_killed_rank_ends_the_run_within_a_minute_naming_the_rank_and_the_last_checkpoint_loads(tmp_path,
                                                                                                    one_thread):
    out = tmp_path / "run"
    run = _torchrun(2, "shapes", str(out), "--steps", "100000", "--batch", "2", "--checkpoint-every", "2", *TINY)
    try:
        deadline = time.monotonic() + 120
        while not (out / "last.pth.tar").exists():
            assert run.poll() is None and time.monotonic() < deadline, "no checkpoint written"
            time.sleep(0.1)
        workers = _children(run.pid)
        victim = next(pid for pid in workers if _rank(pid) == "1")
        killed_at = time.monotonic()
        os.kill(victim, signal.SIGKILL)
        output, _ = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            _kill(run)
    assert time.monotonic() - killed_at < 60
    assert run.returncode != 0
    assert "rank      : 1" in output and "SIGKILL" in output, output[-3000:]  # torchrun's report names it
    model, info = load_checkpoint(out / "last.pth.tar")
    step = torch.load(out / "last.pth.tar", weights_only=True)["global_step"]
    assert step >= 2 and step % 2 == 0 and info.variant == "n"
    # One process continues the two's run from it, and clears what a killed writer may have left.
    assert main(["shapes", str(out), "--steps", str(step + 1), "--batch", "2", "--resume", *TINY]) == 0
    assert torch.load(out / "last.pth.tar", weights_only=True)["global_step"] == step + 1
    assert not list(out.glob(".*.partial"))


def test_export_splits_the_images_across_ranks_with_the_result_of_one_process(tmp_path, monkeypatch, one_thread):
    from test_train import _write_shapes_folder

    from yolopoint_ros.classes import KITTI_CLASSES
    from yolopoint_ros.model import save_checkpoint

    torch.manual_seed(0)
    save_checkpoint(tmp_path / "detector.pth.tar", build_model("n", 7), list(KITTI_CLASSES))
    _write_shapes_folder(tmp_path / "images", 3)
    args = ["export", str(tmp_path / "detector.pth.tar"), str(tmp_path / "images"), "--num-homographies", "2",
            "--threshold", "0.0", "--device", "cpu"]
    assert main([*args[:3], str(tmp_path / "single"), *args[3:]]) == 0
    # A process of a torchrun export needs no process group: its rank and the number of processes suffice.
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    assert main([*args[:3], str(tmp_path / "split"), *args[3:]]) == 0
    assert sorted(p.name for p in (tmp_path / "split").iterdir()) == ["000001.npz"]
    monkeypatch.setenv("RANK", "0")
    assert main([*args[:3], str(tmp_path / "split"), *args[3:]]) == 0
    for stem in ("000000", "000001", "000002"):
        with np.load(tmp_path / "single" / f"{stem}.npz") as a, np.load(tmp_path / "split" / f"{stem}.npz") as b:
            assert np.array_equal(a["points"], b["points"]) and np.array_equal(a["scores"], b["scores"])


def test_a_global_batch_that_does_not_split_and_cuda_only_options_on_cpu_are_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "0")
    assert main(["shapes", str(tmp_path / "a"), "--batch", "3", *TINY]) == 2
    assert "--batch 3 is the global batch: it must be a multiple of the 2 processes" in capsys.readouterr().err
    assert main(["shapes", str(tmp_path / "b"), "--batch", "4", "--micro-batch", "3", *TINY]) == 2
    assert "--micro-batch 3 must divide the 2 images" in capsys.readouterr().err
    monkeypatch.setenv("WORLD_SIZE", "1")
    assert main(["shapes", str(tmp_path / "c"), "--amp", *TINY]) == 2
    assert "--amp and --sync-bn need CUDA" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "c").exists()
