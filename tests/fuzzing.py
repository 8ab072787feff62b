"""How hard the fuzz tests (tests/test_fuzz.py) try: a short form for `make test`, a long form on
demand with `UFMD_FUZZ_EXAMPLES` (the number of inputs per decoder test; README, "Fuzzing")."""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

SHORT_FORM_EXAMPLES = 150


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
