"""The operator's text files (configurations, gains, models): one error that names the file for
every reason one cannot be read, a missing file, a stray non-UTF-8 byte and bad TOML alike."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any


def read_text(path: Path, error: type[Exception]) -> str:
    """The file's text (UTF-8), or `error` with the file's name, what is wrong and the fix."""
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        line = exc.object[:exc.start].count(b"\n") + 1
        raise error(f"{path}: line {line}: byte {exc.object[exc.start]:#04x} is not UTF-8: save the file as UTF-8 "
                    "text") from None


def toml_tables(text: str, source: str, error: type[Exception]) -> dict[str, Any]:
    """The tables of TOML `text` read from `source`, or `error` naming it and what is wrong."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{source}: not valid TOML: {exc}") from None
    except ValueError as exc:  # tomllib lets int() refuse an integer of more than 4300 digits
        reason = str(exc).split(";")[0]  # without Python's advice to raise the limit
        raise error(f"{source}: a number too long to read: {reason}") from None
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise error(f"{source}: arrays or inline tables nested too deep to read") from None
