"""What every console script shares when it refuses its input: one line on stderr, `prog: error: what; the fix`."""

from __future__ import annotations

import errno
import os
import sys
from pathlib import Path

from yolopoint_ros.errors import ConfigError, YolopointError

# What to do about each operating-system refusal a user can cause with a path.
_OS_FIXES = {
    errno.ENOENT: "check the path",
    errno.EACCES: "check its permissions (or run as a user who may use it)",
    errno.EPERM: "check its permissions (or run as a user who may use it)",
    errno.EROFS: "the file system is read-only: choose a writable folder",
    errno.ENOSPC: "the disk is full: free some space or write elsewhere",
    errno.EDQUOT: "the disk quota is used up: free some space or write elsewhere",
    errno.EFBIG: "the file is larger than this process may write (ulimit -f): raise the limit or write elsewhere",
    errno.EISDIR: "it is a folder: give a file",
    errno.ENOTDIR: "a part of the path is a file, not a folder: fix the path",
    errno.EEXIST: "something of that name is in the way (a file where a folder is needed?): remove it or choose "
                  "another path",
    errno.ENAMETOOLONG: "the name is too long: choose a shorter path",
}


def describe_os_error(exc: OSError) -> str:
    """'<path>: <reason>; <what to do>' for an OSError raised on a path."""
    where = exc.filename if exc.filename is not None else "a file"
    reason = exc.strerror or type(exc).__name__
    return f"{where}: {reason}; {_OS_FIXES.get(exc.errno, 'check the path and the disk')}"


def error_message(exc: BaseException) -> str:
    """The one-line text of a refusal: the package's own message, or an OSError described with its fix."""
    text = describe_os_error(exc) if isinstance(exc, OSError) and not isinstance(exc, YolopointError) else str(exc)
    return " ".join(text.split())  # one line, whatever the message held


def report_error(prog: str, exc: BaseException, status: int = 2) -> int:
    """Print `prog: error: <message>` as one line on stderr and return the exit status."""
    print(f"{prog}: error: {error_message(exc)}", file=sys.stderr, flush=True)
    return status


def check_output_path(path: str | os.PathLike, folder: bool = False) -> None:
    """Before the work: ConfigError when the output `path` (a file, or a folder with `folder`) cannot be made there,
    because a part of it is a file, or it is a folder where a file is meant (or the reverse)."""
    path = Path(path)
    if path.exists() and path.is_dir() != folder:
        raise ConfigError(f"{path}: is {'a file' if folder else 'a folder'}; give the path of a "
                          f"{'folder' if folder else 'file'} to write")
    parent = next(p for p in path.parents if p.exists())
    if not parent.is_dir():
        raise ConfigError(f"{parent}: is a file, so {path} cannot be made under it; choose another path")
