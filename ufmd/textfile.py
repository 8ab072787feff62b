"""The operator's text files (configurations, gains, models): one error that names the file for
every reason one cannot be read, a missing file and a stray non-UTF-8 byte alike."""

from __future__ import annotations

from pathlib import Path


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
