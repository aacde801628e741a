"""Which YOLOPoint weights to load: the bundled default, official weights (published URLs, cached verified
download) or a user's file."""

from __future__ import annotations

import hashlib
import http.client
import os
import shutil
import urllib.error
import urllib.request
from pathlib import Path

from yolopoint_ros.data.atomic import atomic_path
from yolopoint_ros.errors import CheckpointError
from yolopoint_ros.model.checkpoint import load_checkpoint

_OFFICIAL_BASE = "https://huggingface.co/antopost/YOLOPoint/resolve/main"
# Name -> URL, as listed in the official repository's README (COCO-pretrained and KITTI fine-tuned).
OFFICIAL_WEIGHTS: dict[str, str] = {
    name: f"{_OFFICIAL_BASE}/{name}.pth.tar?download=true"
    for name in (
        "YOLOPointN", "YOLOPointS", "YOLOPointM", "YOLOPointL",
        "YOLOPointN_kitti", "YOLOPointS_kitti", "YOLOPointM_kitti",
    )
}


# Trained by this project's own tools on its synthetic world (README, "Bundled model"); used when no weights are given.
BUNDLED_WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "YOLOPointN_synth.pth.tar"


def resolve_weights(weights: str | os.PathLike | None) -> Path:
    """The checkpoint to load: `weights` as a path, or the bundled model when it is None or empty."""
    if weights is not None and str(weights) != "":
        return Path(weights)
    if not BUNDLED_WEIGHTS.is_file():
        raise CheckpointError(f"{BUNDLED_WEIGHTS}: the bundled YOLOPoint weights are missing from this install; "
                              "reinstall yolopoint_ros or pass weights explicitly (see `yolopoint_weights list`)")
    return BUNDLED_WEIGHTS


def default_cache_dir() -> Path:
    """$YOLOPOINT_WEIGHTS_DIR, else $XDG_CACHE_HOME/yolopoint_ros, else ~/.cache/yolopoint_ros."""
    if "YOLOPOINT_WEIGHTS_DIR" in os.environ:
        return Path(os.environ["YOLOPOINT_WEIGHTS_DIR"])
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "yolopoint_ros"


def fetch_weights(name: str, url: str | None = None, cache_dir: str | os.PathLike | None = None,
                  sha256: str | None = None, timeout_s: float = 60.0) -> Path:
    """Path of `<name>.pth.tar` in the cache, downloading it first if needed.

    The download goes to a temporary file, is checked (sha256 when given, Content-Length, and that it
    loads as a YOLOPoint checkpoint) and only then renamed into the cache: a broken download leaves
    nothing behind.
    """
    if url is None:
        if name not in OFFICIAL_WEIGHTS:
            choices = ", ".join(OFFICIAL_WEIGHTS)
            raise CheckpointError(f"unknown weights {name!r}: choose one of {choices} or give a URL")
        url = OFFICIAL_WEIGHTS[name]
    target = Path(cache_dir or default_cache_dir()) / f"{name}.pth.tar"
    if target.is_file():
        return target
    with atomic_path(target, clean_stale=True) as tmp:
        _download(url, tmp, timeout_s)
        if sha256 is not None:
            digest = hashlib.sha256(tmp.read_bytes()).hexdigest()
            if digest != sha256.lower():
                raise CheckpointError(f"{url}: sha256 {digest} differs from the expected {sha256}; not cached")
        load_checkpoint(tmp)  # raises CheckpointError for anything that is not a usable checkpoint
    return target


def _download(url: str, dest: Path, timeout_s: float) -> None:
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as response, open(dest, "wb") as out:
            shutil.copyfileobj(response, out, length=1 << 20)
            expected = response.headers.get("Content-Length")
    except (urllib.error.URLError, http.client.HTTPException, OSError) as exc:
        raise CheckpointError(f"{url}: download failed ({exc}); check the URL or download it by hand") from exc
    if expected is not None and dest.stat().st_size != int(expected):
        raise CheckpointError(f"{url}: got {dest.stat().st_size} of {expected} bytes; download interrupted")
