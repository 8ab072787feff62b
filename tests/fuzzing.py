"""How hard the fuzz tests (tests/test_fuzz.py) try: a short form for `make test`, a long form on
demand with `UFMD_FUZZ_EXAMPLES` (the number of inputs per decoder test; README, "Fuzzing")."""

from __future__ import annotations

import contextlib
import os
import sys
from typing import Iterator

from hypothesis import HealthCheck, settings

SHORT_FORM_EXAMPLES = 150
PYTHON_RECURSION_LIMIT = 1000  # CPython's default, which the daemon runs with


def examples() -> int:
    text = os.environ.get("UFMD_FUZZ_EXAMPLES", "")
    return int(text) if text else SHORT_FORM_EXAMPLES


def fuzz(scale: float = 1.0) -> settings:
    """Settings for one decoder's fuzz test; `scale` for a target slower per input than most
    (a file on disk per input), so that the short form stays within its time."""
    return settings(
        max_examples=max(1, round(examples() * scale)),
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
    )


@contextlib.contextmanager
def python_recursion_limit() -> Iterator[None]:
    """CPython's default recursion limit for the body of a test: Hypothesis raises the limit
    while it runs one (for its own frames), and with it, input nested 1,000 deep, which made
    the daemon raise RecursionError, would pass."""
    raised = sys.getrecursionlimit()
    sys.setrecursionlimit(PYTHON_RECURSION_LIMIT)
    try:
        yield
    finally:
        sys.setrecursionlimit(raised)
