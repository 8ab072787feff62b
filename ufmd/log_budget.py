"""Repeated log lines, counted instead of repeated: a flood of bad requests (100,000 of them, say)
must neither fill the journal nor go unseen.

Each kind of line has a window of `window_s`: its first `burst` lines in the window are logged
as they come, the rest are counted, and when the window has passed one line says how many were
held back and the latest of them. `flush` is what says it, so the caller calls it from a loop
that runs anyway (the bus's `step`), and once more at the end.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Callable

WINDOW_S = 10.0
BURST = 10


@dataclass
class _Window:
    start_s: float
    logged: int = 0
    held: int = 0
    level: int = logging.INFO
    latest: str = ""


class LogBudget:
    def __init__(
        self, logger: logging.Logger, window_s: float = WINDOW_S, burst: int = BURST,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.logger = logger
        self.window_s = window_s
        self.burst = burst
        self.clock = clock
        self._windows: dict[str, _Window] = {}

    def log(self, kind: str, level: int, message: str, *args: Any, exc_info: Any = None) -> None:
        """Log `message % args` now if `kind` has lines left in its window, else count it."""
        now_s = self.clock()
        window = self._windows.get(kind)
        if window is not None and now_s - window.start_s >= self.window_s:
            self._close(kind, window, now_s)
            window = None
        if window is None:
            window = self._windows[kind] = _Window(now_s)
        if window.logged < self.burst:
            window.logged += 1
            self.logger.log(level, message, *args, exc_info=exc_info, stacklevel=2)
            return
        window.held += 1
        window.level = max(window.level, level)
        window.latest = message % args if args else message

    def flush(self, everything: bool = False) -> None:
        """Say what the windows that have passed held back (`everything`: all windows, at the end)."""
        now_s = self.clock()
        for kind, window in list(self._windows.items()):
            if everything or now_s - window.start_s >= self.window_s:
                self._close(kind, window, now_s)

    def _close(self, kind: str, window: _Window, now_s: float) -> None:
        del self._windows[kind]
        if window.held:
            self.logger.log(window.level, "%s: %d more like this in %.1f s, not logged one by one; the latest: %s",
                            kind, window.held, now_s - window.start_s, window.latest)
