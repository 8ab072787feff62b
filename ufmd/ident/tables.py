"""Text records as labs publish them: CSV and whitespace-separated tables, read into columns
that are converted to numbers only when they are chosen, so that a column nobody asked for
(a trailing separator's empty one, a `Ts` given in the first row only, a comment column) cannot
stop a file from loading.

A file is, from the top: optional metadata, an optional header row, then the data.

- Metadata: comment lines (`#` or `%`) of the form `key: value` or `key = value`, and rows
  before the header of the form `key, value` (ufmd.ident.metadata lists the keys);
- the header: the last row before the first data row; `name [unit]` or `name (unit)` gives a
  unit;
- the data: from the first row whose fields are all numbers or empty. Fields are separated by
  `,`, `;` or tab in a .csv (the one most used in its first lines), by blanks elsewhere;
  quotes around fields are removed.

A column named as a period (`Ts`, `fs`, ...) with a value in its first data row only (or the
same value in every row) is the period, not a signal.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ufmd.ident.metadata import DataError, Metadata, metadata_of, period_key

DELIMITERS = (",", ";", "\t")
COMMENTS = ("#", "%")
#: How many lines the delimiter is chosen from.
SNIFF_LINES = 20
_UNIT = re.compile(r"^(?P<name>.*?)\s*[\[(](?P<unit>[^\[\]()]*)[\])]$")

#: A row of fields and the physical line it ends on.
Row = tuple[int, list[str]]


@dataclass(frozen=True)
class TextColumn:
    """One column of a table: its name, unit, and where its values come from."""

    label: str
    unit: str
    rows: Sequence[Row]
    index: int

    @property
    def name(self) -> str:
        """The label without its unit: `y [rad]` is chosen as `y` too."""
        match = _UNIT.match(self.label)
        return match.group("name") if match else self.label

    def cell(self, row: Row) -> str:
        fields = row[1]
        return fields[self.index].strip() if self.index < len(fields) else ""

    def is_empty(self) -> bool:
        return all(not self.cell(row) for row in self.rows)

    def values(self, path: Path) -> np.ndarray:
        """The column as numbers, or a DataError naming the line, the column and the field."""
        out = np.empty(len(self.rows))
        for k, row in enumerate(self.rows):
            text = self.cell(row)
            try:
                out[k] = float(text)
            except ValueError:
                where = f"{path}: line {row[0]}, column '{self.label}'"
                if self.index >= len(row[1]):
                    raise DataError(f"{where}: missing (the line has {len(row[1])} field(s))") from None
                raise DataError(f"{where}: '{text}' is not a number") from None
        return out


@dataclass(frozen=True)
class ArrayColumn:
    """A column already in numbers: a vector, or a matrix's column, of a .mat or .npz file."""

    label: str
    array: np.ndarray
    unit: str = ""

    @property
    def name(self) -> str:
        return self.label

    def values(self, path: Path) -> np.ndarray:
        return self.array


@dataclass(frozen=True)
class Table:
    """The columns of a file, before any is chosen, and what the file says about itself."""

    columns: tuple[TextColumn | ArrayColumn, ...]
    metadata: Metadata

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(c.label for c in self.columns)


def read_csv(path: Path) -> Table:
    lines, comments = _split_comments(_read_text(path))
    delimiter = _delimiter([text for _, text in lines[:SNIFF_LINES]])
    numbers = [number for number, _ in lines]
    reader = csv.reader((text for _, text in lines), delimiter=delimiter, skipinitialspace=True)
    rows: list[Row] = []
    try:
        for fields in reader:
            if any(field.strip() for field in fields):
                rows.append((numbers[reader.line_num - 1], fields))
    except csv.Error as exc:
        raise DataError(f"{path}: line {numbers[min(reader.line_num, len(numbers)) - 1]}: not CSV: {exc}") from None
    return _table(path, rows, comments)


def read_whitespace(path: Path) -> Table:
    lines, comments = _split_comments(_read_text(path))
    rows = [(number, [_unquoted(field) for field in text.split()]) for number, text in lines]
    return _table(path, rows, comments)


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise DataError(f"{path}: not a text file (and not .mat or .npz by its suffix)") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read: {exc.strerror}") from None


def _split_comments(text: str) -> tuple[list[tuple[int, str]], list[tuple[int, str]]]:
    """(numbered non-blank lines without their comments, numbered comments)."""
    lines, comments = [], []
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if stripped.startswith(COMMENTS):
            comments.append((number, stripped[1:].strip()))
        elif stripped:
            lines.append((number, line))
    return lines, comments


def _delimiter(first_lines: list[str]) -> str:
    counts = {d: sum(line.count(d) for line in first_lines) for d in DELIMITERS}
    best = max(DELIMITERS, key=lambda d: counts[d])
    return best if counts[best] else ","


def _unquoted(field: str) -> str:
    return field[1:-1] if len(field) >= 2 and field[0] == field[-1] and field[0] in "\"'" else field


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _is_data(fields: list[str]) -> bool:
    cells = [f.strip() for f in fields]
    return any(cells) and all(not c or _is_number(c) for c in cells)


def _table(path: Path, rows: list[Row], comments: list[tuple[int, str]]) -> Table:
    first = next((i for i, (_, fields) in enumerate(rows) if _is_data(fields)), None)
    if first is None:
        raise DataError(f"{path}: a header but no data rows" if rows else f"{path}: no data rows")
    first_line = rows[first][0]
    header = [_unquoted(f.strip()) for f in rows[first - 1][1]] if first else []
    pairs = [(*_pair(text), f"line {n}") for n, text in comments if n < first_line and _pair(text)[0]]
    pairs += [(_unquoted(f[0].strip()), ",".join(c.strip() for c in f[1:]), f"line {n}")
              for n, f in rows[: max(first - 1, 0)] if len(f) > 1]
    body = rows[first:]
    _check_widths(path, header, body)
    width = max([len(header)] + [len(fields) for _, fields in body])
    labels = [header[i] if i < len(header) and header[i] else f"column {i}" for i in range(width)]
    columns = [TextColumn(label, _unit(label), body, i) for i, label in enumerate(labels)]
    columns = [c for c in columns if _named(header, c.index) or not c.is_empty()]  # not an empty trailing one
    metadata = metadata_of(path, pairs)
    signals = []
    for column in columns:
        period = _period_column(path, column)
        if period is None:
            signals.append(column)
        else:
            metadata = metadata.with_period(*period)
    _check_unique(path, signals)
    return Table(tuple(signals), metadata)


def _named(header: list[str], index: int) -> bool:
    return index < len(header) and bool(header[index])


def _pair(text: str) -> tuple[str, str]:
    """`key: value` or `key = value` of a comment line; ('', '') for any other comment."""
    match = re.match(r"^\s*([A-Za-z_][\w.]*)\s*[:=]\s*(.*?)\s*$", text)
    return (match.group(1), match.group(2)) if match else ("", "")


def _check_widths(path: Path, header: list[str], body: list[Row]) -> None:
    """A data row longer than the header is misaligned, unless what sticks out is empty (a
    trailing separator)."""
    if not header:
        return
    for number, fields in body:
        if any(f.strip() for f in fields[len(header):]):
            raise DataError(f"{path}: line {number} has {len(fields)} fields, the header {len(header)}")


def _check_unique(path: Path, columns: list[TextColumn]) -> None:
    labels = [c.label for c in columns]
    duplicated = sorted({label for label in labels if labels.count(label) > 1})
    if duplicated:
        raise DataError(f"{path}: header names column(s) {duplicated} more than once")


def _unit(label: str) -> str:
    match = _UNIT.match(label)
    return match.group("unit").strip() if match else ""


def _period_column(path: Path, column: TextColumn) -> tuple[float, str] | None:
    """(Ts in seconds, where it was read) when the column gives the period rather than a signal."""
    key = period_key(column.name)
    if key is None:
        return None
    cells = [column.cell(row) for row in column.rows]
    if not cells[0] or any(c and c != cells[0] for c in cells[1:]):
        return None
    try:
        value = float(cells[0])
    except ValueError:
        raise DataError(f"{path}: line {column.rows[0][0]}, column '{column.label}': '{cells[0]}' is not a "
                        "number") from None
    return key.seconds(path, value, f"column '{column.label}'"), f"column '{column.label}', line {column.rows[0][0]}"
