"""Every misuse case of tests/misuse.py: one line that names the thing (and mostly the fix), the
expected exit status, never a traceback, and no half-written output after an interrupt. The
cases run once, in parallel, against one daemon; each is then judged on its own."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from misuse import CASES, Outcome, fixtures, run_all


#: A signalled command ends because of its signal: well before its own timeouts (60 s) and
#: before Zenoh would have given up connecting to a listener that never answers (10 s).
AFTER_SIGNAL_S = 5.0


@pytest.fixture(scope="module")
def outcomes() -> dict[str, tuple[Outcome, Path]]:
    with fixtures() as fx:
        yield {o.case.what: (o, fx.folder) for o in run_all(fx)}


@pytest.mark.parametrize("what", [case.what for case in CASES])
def test_a_misuse_gets_one_clear_line_and_its_exit_status(outcomes, what):
    outcome, folder = outcomes[what]
    case = outcome.case
    assert not outcome.traceback, outcome.output
    assert outcome.exit_status == case.exit_status, outcome.output
    assert re.search(case.says, outcome.line), outcome.output
    if case.signal:
        assert outcome.after_signal_s < AFTER_SIGNAL_S, outcome.output
    if case.leaves_no:
        assert not (folder / case.leaves_no).exists(), outcome.output
        assert not list(folder.glob(f".{case.leaves_no}*")), outcome.output  # no staging folder or spool either
