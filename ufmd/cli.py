# PYTHON_ARGCOMPLETE_OK
"""`ufmd ...`: the operator's command line, and how every command ends: in one line and an exit
status, never a traceback (`--debug` shows one).

This module imports nothing at load time that Python has not already loaded, so that Ctrl-C or
SIGTERM at any moment of a command's start-up lands in `main`; the parser and the sub-commands
(ufmd.parser) are imported from there.
"""

from __future__ import annotations

import signal
import sys

EXIT_FAILED = 1  # refused, rejected, faulted, or an unexpected error
EXIT_USAGE = 2  # a bad option, file or value
EXIT_INTERRUPTED = 128 + signal.SIGINT  # as a shell reports a command Ctrl-C ended
EXIT_TERMINATED = 128 + signal.SIGTERM

#: Errors whose text is already the sentence for the operator, by the module that defines them
#: and the word that introduces them. A module that is not loaded cannot have raised its error,
#: so none is imported to recognise one.
USER_ERRORS = (
    ("ufmd.typed", "ConfigError", "error"),
    ("ufmd.arx", "ModelError", "error"),
    ("ufmd.ident.data", "DataError", "error"),
    ("ufmd.output_folder", "OutputError", "error"),
    ("ufmd.run_files", "RunError", "error"),
    ("ufmd.hal", "HalError", "hardware error"),
)


class Terminated(BaseException):
    """SIGTERM before the command set its own handler (as KeyboardInterrupt is for SIGINT)."""


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    debug = "--debug" in argv
    previous = _on_sigterm(_terminate)
    try:
        from ufmd import parser

        args = parser.parse(argv)
        parser.set_up_logging()
        return args.handler(args)
    except KeyboardInterrupt as exc:
        return _ended(exc, "interrupted (Ctrl-C)", EXIT_INTERRUPTED, debug)
    except Terminated as exc:
        return _ended(exc, "terminated (SIGTERM)", EXIT_TERMINATED, debug)
    except Exception as exc:  # the one place that turns any error into one line
        return _failed(exc, debug)
    finally:
        _on_sigterm(previous)


def _on_sigterm(handler):
    """Set SIGTERM's handler and return the previous one (a no-op outside the main thread)."""
    try:
        return signal.signal(signal.SIGTERM, handler)
    except (ValueError, TypeError):  # not the main thread, or no previous Python-level handler
        return handler


def _terminate(signum: int, frame: object) -> None:
    raise Terminated()


def _ended(exc: BaseException, what: str, code: int, debug: bool) -> int:
    _traceback(debug)
    detail = f": {exc}" if str(exc) else ""
    off_the_line = "\n" if sys.stderr.isatty() else ""  # of the ^C the terminal echoed, or a progress bar
    print(f"{off_the_line}ufmd: {what}{detail}", file=sys.stderr)
    return code


def _failed(exc: Exception, debug: bool) -> int:
    _traceback(debug)
    for module, name, label in USER_ERRORS:
        cls = getattr(sys.modules.get(module), name, None)
        if cls is not None and isinstance(exc, cls):
            print(f"ufmd: {label}: {exc}", file=sys.stderr)
            return EXIT_FAILED if label == "hardware error" else EXIT_USAGE
    if isinstance(exc, OSError) and exc.filename:
        print(f"ufmd: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return EXIT_FAILED
    hint = "" if debug else " (a bug: run it again with --debug and report the traceback)"
    print(f"ufmd: internal error: {type(exc).__name__}: {exc}{hint}", file=sys.stderr)
    return EXIT_FAILED


def _traceback(debug: bool) -> None:
    if debug:
        import traceback

        traceback.print_exc()
