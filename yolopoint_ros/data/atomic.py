"""Files we write are complete or absent: write to a temporary sibling, then rename."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike, suffix: str = "", clean_stale: bool = False) -> Iterator[Path]:
    """Yield a temporary path next to `target`; on success it is renamed to `target`, on error removed.

    Works for files and for folders (a rosbag2 is a folder): whatever the caller creates at the yielded
    path replaces `target` in one rename. The temporary folder's name holds the writer's pid: with
    clean_stale, leftovers of a killed writer (SIGKILL skips every clean-up) are removed first. It costs a
    scan of the folder, so it is meant for big, long writes (bags, downloads), not for every small file.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    if clean_stale:
        remove_stale_partials(target.parent, target.name)
    try:
        tmp_dir = Path(tempfile.mkdtemp(prefix=f".{target.name}.{os.getpid()}.", suffix=".partial",
                                        dir=target.parent))
    except OSError as exc:
        raise _naming(exc, target) from exc
    tmp = tmp_dir / (target.name + suffix)
    try:
        yield tmp
        os.replace(tmp, target)
    except OSError as exc:
        if exc.filename is None or str(exc.filename).startswith(str(tmp_dir)):
            raise _naming(exc, target) from exc
        raise
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)


def _naming(exc: OSError, target: Path) -> OSError:
    """The same error about `target`: a failed write names the file the user asked for, not our temporary."""
    return OSError(exc.errno, exc.strerror or str(exc), str(target))


def remove_stale_partials(folder: str | os.PathLike, name: str = "*") -> None:
    """Remove the temporary folders that writers of `folder/name` (default: any file) left when they were killed."""
    for leftover in Path(folder).glob(f".{name}.*.partial"):
        pid = leftover.name[:-len(".partial")].rsplit(".", 2)[-2]  # .<name>.<pid>.<random>.partial
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(leftover, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


@contextlib.contextmanager
def removed_on_failure(*targets: str | os.PathLike) -> Iterator[None]:
    """For outputs of many files (a dataset, a trajectory and its stamps): whatever of `targets` did not exist
    before is removed again when the block fails, with the folders made for it, so a failed run leaves nothing."""
    created = [path for path in map(Path, targets) if not (path.exists() or path.is_symlink())]
    made_folders = {folder for path in created for folder in path.parents if not folder.exists()}
    try:
        yield
    except BaseException:
        for path in created:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
        for folder in sorted(made_folders, key=lambda p: len(p.parts), reverse=True):
            with contextlib.suppress(OSError):
                folder.rmdir()  # only when empty
        raise
