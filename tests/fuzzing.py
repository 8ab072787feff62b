"""How hard the fuzz tests (tests/test_fuzz.py) try, and how many inputs they gave each decoder.

Each Hypothesis example of a byte-level decoder is one structured input and `MUTANTS` mutants
of it (bits flipped, bytes inserted, cut, repeated, tokens a decoder must survive spliced in),
made from a seed Hypothesis draws: Hypothesis finds the structure, the mutants cost next to
nothing to make, and a failure still replays and shrinks. A short form runs in `make test`; the
long form sets UFMD_FUZZ_EXAMPLES (README, "Fuzzing"), and the run ends with the count of inputs
per decoder.
"""

from __future__ import annotations

import contextlib
import os
import random
import sys
from typing import Iterator

from hypothesis import HealthCheck, settings

SHORT_FORM_EXAMPLES = 150
MUTANTS = 9
PYTHON_RECURSION_LIMIT = 1000  # CPython's default, which the daemon runs with
#: What a decoder must survive, spliced into mutants: nesting, huge numbers, delimiters, headers.
TOKENS = (b"[", b"{", b"]", b"}", b"\x91", b"\xdc\xff\xff", b"\x81", b"1e309", b"9" * 40, b"\x00", b"\xff",
          b'"', b",", b"\n", b"=", b"nan", b"-", b"MATLAB 5.0", b"PK\x03\x04")

#: Inputs given to each decoder in this run, by name (`inputs` counts them).
TALLY: dict[str, int] = {}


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


def inputs(decoder: str, first: bytes, seed: int, mutants: int = MUTANTS) -> Iterator[bytes]:
    """`first`, then `mutants` mutants of it made from `seed`; each counted for `decoder`."""
    rng = random.Random(seed)
    count(decoder)
    yield first
    for _ in range(mutants):
        count(decoder)
        yield mutant(first, rng)


def count(decoder: str) -> None:
    """One more input given to `decoder`."""
    TALLY[decoder] = TALLY.get(decoder, 0) + 1


def mutant(data: bytes, rng: random.Random) -> bytes:
    out = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        at = rng.randrange(len(out) + 1)
        operation = rng.randrange(6)
        if operation == 0 and out:
            out[min(at, len(out) - 1)] ^= 1 << rng.randrange(8)
        elif operation == 1:
            out[at:at] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 3)))
        elif operation == 2:
            del out[at:at + rng.randint(1, 8)]
        elif operation == 3:
            out[at:at] = out[at:at + rng.randint(1, 64)] * rng.randint(1, 16)
        elif operation == 4:
            out[at:at] = rng.choice(TOKENS) * rng.choice((1, 1, 2, 64, 1000))
        else:
            del out[at:]
    return bytes(out)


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
