"""Lines fit the terminal: the daemon's status line and `ufmd watch` in 80 columns and more on a
wider terminal, all of it in a pipe, and '-' where a value does not exist (no `r=+nan`)."""

from __future__ import annotations

import io

from ufmd.client import TelemetryTally
from ufmd.client_commands import _watch_line
from ufmd.columns import fit, signed, width_of
from ufmd.config import Config
from ufmd.daemon import _status_line, build_system

FIELDS = [(0, "t=1.00 s"), (0, "IDLE"), (2, "wake p99=100 us"), (1, "overruns=0"), (3, "compute p99=90 us")]


def test_fit_leaves_out_the_least_useful_fields_first_and_never_cuts_one():
    assert fit(FIELDS, None) == "t=1.00 s IDLE wake p99=100 us overruns=0 compute p99=90 us"
    assert fit(FIELDS, 45) == "t=1.00 s IDLE wake p99=100 us overruns=0"
    assert fit(FIELDS, 30) == "t=1.00 s IDLE overruns=0"
    assert fit(FIELDS, 5) == "t=1.00 s IDLE"  # what must be shown is shown, however narrow


def test_a_value_that_does_not_exist_is_a_dash_in_its_column():
    assert signed(float("nan"), 3, 6) == "     -" and signed(0.3, 3, 6) == "+0.300"


def test_width_is_the_terminal_s_and_none_for_a_pipe_or_a_file():
    assert width_of(io.StringIO()) is None


def test_the_daemon_s_status_line_fits_80_columns_and_shows_more_when_wider():
    loop = build_system(Config(), virtual_time=True).loop  # IDLE: no reference yet
    narrow = _status_line(loop, 100, 80)
    assert len(narrow) < 80 and "nan" not in narrow
    assert "IDLE" in narrow and "r=     -" in narrow and "overruns=0" in narrow and "misses=0" in narrow
    wide = _status_line(loop, 100, 160)
    assert "wake p99=" in wide and "compute p99=" in wide and wide == _status_line(loop, 100, None)


def test_watch_fits_80_columns_and_shows_the_gains_when_wider():
    state = TelemetryTally()
    state.add({"seq": 0, "n": 1, "t": [1234.5], "r": [None], "y": [0.1], "u": [-1.25], "accel": [-6.7], "state": [0],
               "gains": {"kp": 6.0, "ki": 4.4613, "kd": 0.5}})
    narrow = _watch_line(state, 100.0, 80)
    assert len(narrow) < 80 and "0 lost" in narrow and "r=   -    rad" in narrow
    assert "Kp=6 Ki=4.4613 Kd=0.5" in _watch_line(state, 100.0, 130)
