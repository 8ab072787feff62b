"""Every misuse case of tests/misuse.py: one line that names the thing (and mostly the fix), the
expected exit status, never a traceback, and no half-written output after an interrupt. The
cases run once, in parallel, against one daemon; each is then judged on its own."""

from __future__ import annotations

import re

import pytest

from misuse import CASES, Outcome, fixtures, run_all


@pytest.fixture(scope="module")
def outcomes() -> dict[str, tuple[Outcome, object]]:
    with fixtures() as (folder, daemon):
        yield {o.case.what: (o, folder) for o in run_all(folder, daemon)}


@pytest.mark.parametrize("what", [case.what for case in CASES])
def test_a_misuse_gets_one_clear_line_and_its_exit_status(outcomes, what):
    outcome, folder = outcomes[what]
    case = outcome.case
    assert not outcome.traceback, outcome.output
    assert outcome.exit_status == case.exit_status, outcome.output
    assert re.search(case.says, outcome.first_line), outcome.output
    if case.leaves_no:
        assert not (folder / case.leaves_no).exists(), outcome.output
        assert not list(folder.glob(f".{case.leaves_no}*")), outcome.output  # no staging folder or spool either
