"""The one progress bar of the command-line tools: redrawn in place on a terminal, sparse lines in a log."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressBar:
    """`label [#####.....] done/total unit text` on `stream` (stderr by default).

    On a terminal the line is redrawn at most every 0.2 s; otherwise (CI logs, pipes) a plain line is
    written every `every` items and at the end, so logs stay short.
    """

    def __init__(self, total: int, label: str = "", unit: str = "", every: int | None = None,
                 stream: TextIO | None = None, enabled: bool = True, width: int = 30):
        self.total, self.label, self.unit, self.width, self.enabled = max(total, 1), label, unit, width, enabled
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.every = every or max(self.total // 10, 1)
        self._start = self._drawn_at = time.perf_counter()

    def update(self, done: int, text: str = "") -> None:
        now = time.perf_counter()
        finished = done >= self.total
        if not self.enabled or (self.tty and now - self._drawn_at < 0.2 and not finished):
            return
        if not self.tty and done % self.every and not finished:
            return
        self._drawn_at = now
        filled = int(self.width * min(done, self.total) / self.total)
        rate = done / max(now - self._start, 1e-9)
        counts = f"{done}/{self.total} {self.unit}".rstrip()
        bar = f"[{'#' * filled}{'.' * (self.width - filled)}] {counts} {text or f'{rate:.1f}/s'}"
        line = f"{self.label} {bar}" if self.label else bar
        self.stream.write(f"\r{line}" + ("\n" if finished else "") if self.tty else line + "\n")
        self.stream.flush()
