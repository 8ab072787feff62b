"""A flood of one kind of log line is counted, not repeated, and nothing of it is lost."""

from __future__ import annotations

import logging

from ufmd.log_budget import LogBudget


class Clock:
    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def messages_of(caplog) -> list[str]:
    return [record.getMessage() for record in caplog.records]


def budget_and_clock(burst: int) -> tuple[LogBudget, Clock]:
    clock = Clock()
    return LogBudget(logging.getLogger("test.budget"), window_s=10.0, burst=burst, clock=clock), clock


def test_the_first_lines_of_a_kind_are_logged_and_the_rest_counted_when_the_window_ends(caplog):
    budget, clock = budget_and_clock(burst=3)
    with caplog.at_level(logging.INFO, "test.budget"):
        for i in range(1000):
            budget.log("refusals", logging.WARNING, "refused %d", i)
        budget.flush()
        assert messages_of(caplog) == ["refused 0", "refused 1", "refused 2"]  # the window has not ended
        clock.now_s = 10.0
        budget.flush()
    assert messages_of(caplog)[3:] == ["refusals: 997 more like this in 10.0 s, not logged one by one; the latest: refused 999"]
    assert caplog.records[3].levelno == logging.WARNING


def test_kinds_have_windows_of_their_own_and_a_new_window_logs_again(caplog):
    budget, clock = budget_and_clock(burst=1)
    with caplog.at_level(logging.INFO, "test.budget"):
        budget.log("a", logging.WARNING, "a1")
        budget.log("a", logging.WARNING, "a2")
        budget.log("b", logging.ERROR, "b1")
        clock.now_s = 12.0
        budget.log("a", logging.WARNING, "a3")  # closes a's window first, then logs in the new one
    assert messages_of(caplog) == ["a1", "b1", "a: 1 more like this in 12.0 s, not logged one by one; the latest: a2", "a3"]


def test_flushing_everything_says_what_every_window_holds(caplog):
    budget, clock = budget_and_clock(burst=1)
    with caplog.at_level(logging.INFO, "test.budget"):
        budget.log("a", logging.WARNING, "a1")
        budget.log("a", logging.WARNING, "a2")
        clock.now_s = 1.5
        budget.flush(everything=True)
        budget.flush(everything=True)  # said once
    assert messages_of(caplog) == ["a1", "a: 1 more like this in 1.5 s, not logged one by one; the latest: a2"]
