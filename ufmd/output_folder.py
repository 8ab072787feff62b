"""Output folders that appear whole or not at all: `ufmd identify` and `ufmd tune` write into a
staging folder beside the one asked for and rename it into place when everything is written, so
that an interrupt or an error leaves that folder as it was (a kill leaves the staging folder,
`.NAME.partial-PID`, and says so by its name)."""

from __future__ import annotations

import contextlib
import fnmatch
import os
import shutil
import signal
from pathlib import Path
from typing import Iterator

#: What ufmd writes into an output folder: a folder holding these alone is an earlier output,
#: replaced whole by the next; one holding anything else is refused, never deleted.
OUTPUT_FILES = ("summary.*", "best_*.toml", "gains.toml", "*.png")


class OutputError(ValueError):
    """An output folder that cannot be written or replaced; the text says why and what to do."""


@contextlib.contextmanager
def staged(out: Path, folders: tuple[str, ...] = ()) -> Iterator[Path]:
    """A new empty folder to write into; it becomes `out` when the block ends without error.
    `folders`: the subfolders the command writes (`ufmd demo`'s), which an earlier output may hold."""
    out = Path(os.path.abspath(out))
    _check_replaceable(out, folders)
    stage = out.with_name(f".{out.name}.partial-{os.getpid()}")
    shutil.rmtree(stage, ignore_errors=True)
    try:
        stage.mkdir(parents=True)
    except OSError as exc:
        raise OutputError(f"{out}: cannot write there: {exc.strerror}") from None
    try:
        yield stage
    except KeyboardInterrupt:
        shutil.rmtree(stage, ignore_errors=True)
        raise KeyboardInterrupt(f"{out} is as it was") from None
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    _swap_in(stage, out)


def _check_replaceable(out: Path, folders: tuple[str, ...]) -> None:
    if not out.exists():
        return
    if not out.is_dir():
        raise OutputError(f"{out} is a file: name a folder for the output")
    foreign = sorted(p.name for p in out.iterdir()
                     if not (p.is_file() and any(fnmatch.fnmatch(p.name, pattern) for pattern in OUTPUT_FILES))
                     and not (p.is_dir() and p.name in folders))
    if foreign:
        raise OutputError(f"{out} holds files ufmd did not write ({', '.join(foreign[:3])}"
                          f"{', ...' if len(foreign) > 3 else ''}): name a new or empty folder")


def _swap_in(stage: Path, out: Path) -> None:
    """Rename `stage` to `out` (the earlier `out` moved aside first), with Ctrl-C and SIGTERM
    held off between the two renames, then delete the earlier output."""
    old = out.with_name(f".{out.name}.old-{os.getpid()}")
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        if out.exists():
            os.rename(out, old)
        os.rename(stage, out)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
    shutil.rmtree(old, ignore_errors=True)
