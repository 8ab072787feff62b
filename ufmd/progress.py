"""A one-line progress bar on stderr for long work (identify, tune); silent where stderr is not a terminal."""

from __future__ import annotations

import sys
import time
from typing import Callable, TextIO

#: A progress callback: (steps done, steps in all, what was just done).
Progress = Callable[[int, int, str], None]


class ProgressBar:
    """Used as a context, it ends its line however the work ends (an interrupt, an error), so
    that what is printed next starts a line of its own."""

    WIDTH = 30

    def __init__(self, stream: TextIO | None = None, enabled: bool | None = None) -> None:
        stream = sys.stderr if stream is None else stream
        self._stream = stream
        self._enabled = stream.isatty() if enabled is None else enabled
        self._started = time.perf_counter()
        self._mid_line = False

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._mid_line:
            self._stream.write("\n")
            self._stream.flush()
            self._mid_line = False

    def __call__(self, done: int, total: int, label: str) -> None:
        if not self._enabled:
            return
        filled = round(self.WIDTH * done / total) if total else self.WIDTH
        elapsed = time.perf_counter() - self._started
        self._stream.write(f"\r[{'#' * filled}{'-' * (self.WIDTH - filled)}] {done}/{total} {label:<16} {elapsed:6.1f} s")
        self._mid_line = done < total
        if not self._mid_line:
            self._stream.write("\n")
        self._stream.flush()
