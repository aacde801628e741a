"""Reading the line-based text files of the KITTI layout (poses, calib.txt, times.txt, labels): one check each for
a missing, unreadable or binary file and for a field that is not a finite number, all naming the file and line."""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from pathlib import Path

from yolopoint_ros.errors import DatasetError


def numbered_lines(path: Path, what: str) -> Iterator[tuple[int, str]]:
    """(line number, line) of each non-blank line of a UTF-8 text file; DatasetError when it is missing, a
    folder, unreadable or binary.

    `what` says what the file holds, e.g. "a KITTI poses file (12 numbers per line)"; it ends each message.
    """
    if path.is_dir():
        raise DatasetError(f"{path}: is a folder; expected {what}")
    if not path.is_file():
        raise DatasetError(f"{path}: not found; expected {what}")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot be read ({exc.strerror}); check its permissions. Expected {what}") from exc
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line_no = data.count(b"\n", 0, exc.start) + 1
        raise DatasetError(f"{path}:{line_no}: not a text file (byte 0x{data[exc.start]:02x} is not UTF-8); "
                           f"expected {what}") from exc
    return ((line_no, line) for line_no, line in enumerate(text.splitlines(), start=1) if line.strip())


def finite_numbers(fields: Sequence[str], where: str, count: int, what: str) -> list[float]:
    """`count` finite floats from `fields`; DatasetError at `where` ('file:line') naming the bad field."""
    if len(fields) != count:
        raise DatasetError(f"{where}: {len(fields)} values, expected {count} ({what})")
    values = []
    for column, field in enumerate(fields, start=1):
        try:
            value = float(field)
        except ValueError:
            raise DatasetError(f"{where}: value {column} {field!r} is not a number; expected {what}") from None
        if not math.isfinite(value):
            raise DatasetError(f"{where}: value {column} is {field!r}; every value must be finite ({what})")
        values.append(value)
    return values
