"""The suite's shared set-up (the paper's model warnings are filtered in pytest.ini). HAL
implementations register themselves in `hal_factories` so that the contract suite
(tests/test_hal_contract.py) runs over every one of them."""

from __future__ import annotations

import signal
from pathlib import Path

# A suite started in the background of a non-interactive shell (`make test &`) inherits SIGINT
# ignored, and so would every process it starts, which the tests of Ctrl-C need to receive it.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

#: Measured data the tests use, with its provenance and licence (tests/data/README.md).
TEST_DATA = Path(__file__).resolve().parent / "data"


def pytest_terminal_summary(terminalreporter):
    """The count of inputs each decoder was given by the fuzz tests (tests/fuzzing.py), if any ran."""
    from fuzzing import TALLY

    if TALLY:
        terminalreporter.section("fuzz inputs per decoder")
        for decoder, count in TALLY.items():
            terminalreporter.write_line(f"{count:>12,}  {decoder}")
        terminalreporter.write_line(f"{sum(TALLY.values()):>12,}  in all")
