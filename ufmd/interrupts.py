"""Ctrl-C and SIGTERM held off across a fork.

A signal whose Python handler runs while the process forks raises inside an at-fork hook
(logging's, for one), where Python prints "Exception ignored" and drops it: Ctrl-C then does
nothing, or the caller never learns of the child it started. So a command that forks (the
figure workers, the demo's daemon) records the signal for the fork's duration and hands it to
its own handler after.
"""

from __future__ import annotations

import contextlib
import signal
from typing import Iterator

INTERRUPTS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def interrupts_held() -> Iterator[None]:
    """For the block, in the main thread: a SIGINT or SIGTERM is recorded, then raised to its
    handler once the block is over."""
    came: list[int] = []
    handlers = {s: signal.signal(s, lambda signum, frame: came.append(signum)) for s in INTERRUPTS}
    try:
        yield
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
    if came:
        signal.raise_signal(came[0])
