"""Lines that fit the terminal they are printed on: a line is a list of fields, and the least
useful fields are left out, whole, until the rest fits; a pipe, a file or the journal gets them
all."""

from __future__ import annotations

import math
import os
import textwrap
from typing import Sequence, TextIO

#: A field of a line: its rank (0 always shown; the highest rank is the first left out) and text.
Field = tuple[int, str]


def width_of(stream: TextIO) -> int | None:
    """The columns of the terminal `stream` writes to ($COLUMNS if set); None for anything else."""
    try:
        if not stream.isatty():
            return None
        columns = os.environ.get("COLUMNS", "")
        return int(columns) if columns.isdigit() and int(columns) > 0 else os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, OSError, ValueError):  # no file descriptor (a StringIO), or a closed one
        return None


def fit(fields: Sequence[Field], width: int | None) -> str:
    """The fields in their order, joined by spaces, in fewer than `width` columns (the last column
    stays free, so that a terminal does not wrap a line redrawn in place)."""
    kept = list(fields)
    line = " ".join(text for _, text in kept)
    while width is not None and len(line) >= width and any(rank for rank, _ in kept):
        worst = max(rank for rank, _ in kept)
        drop = max(i for i, (rank, _) in enumerate(kept) if rank == worst)
        del kept[drop]
        line = " ".join(text for _, text in kept)
    return line


def signed(value: float, decimals: int, width: int = 0) -> str:
    """`value` with its sign, or '-' where there is none (NaN: no reference, no reading)."""
    return f"{value:+{width}.{decimals}f}" if math.isfinite(value) else f"{'-':>{width}}"


def wrap(text: str, width: int | None) -> str:
    """A long line of a report folded at spaces to `width`, its continuations indented; whole
    where there is no width (a log reader parses it as one line)."""
    if width is None:
        return text
    return textwrap.fill(text, width - 1, subsequent_indent="  ", break_long_words=False, break_on_hyphens=False)
