"""A loop on the simulated rig with its bus link and the daemon's recordings, stepped by the
test in virtual time: `cmd record` as the bus sends it and the main thread serves it."""

from __future__ import annotations

import functools
import time
from pathlib import Path

from rig import run_cycles, sim_system
from ufmd import messages
from ufmd.bus_link import BusLink
from ufmd.config import LoopConfig
from ufmd.daemon import run_metadata
from ufmd.link import Link
from ufmd.recordings import RunRecordings
from ufmd.run_files import RUNS_DIR, Run, find_run

DEADLINE_S = 10.0


class Desk:
    """A loop on the simulated rig, its bus link with the bus's end in the test's hands, and the
    recordings the main thread would serve, in a state directory under tmp_path."""

    def __init__(self, tmp_path: Path, capacity: int = 1 << 16, period_s: float = 0.01, **sections) -> None:
        """`sections` replace parts of the default configuration, as for rig.sim_system."""
        self.system = sim_system(running=False, loop=LoopConfig(period_s=period_s, telemetry_capacity=capacity),
                                 **sections)
        self.loop = self.system.loop
        self.state_dir = tmp_path / "state"
        self.recordings = RunRecordings(self.state_dir / RUNS_DIR, self.loop.telemetry,
                                        functools.partial(run_metadata, self.system))
        ours, theirs = Link.pair()
        self.bus_end = Link(theirs)
        self.link = BusLink(self.loop, 16, None, self.recordings.submit)
        self.link.attach(ours)
        self.loop.slack = self.link.poll
        self._ids = iter(range(1, 1000))

    def record(self, action: str, label: str = "") -> dict:
        """Ask as the bus would, serve it as the main thread does, and return the reply."""
        arguments, requester = messages.parse_command_request("record", {"v": 1, "action": action, "label": label,
                                                                         "requester": "tester"})
        request_id = next(self._ids)
        self.bus_end.send({"kind": "request", "id": request_id, **messages.command_request("record", arguments, requester)})
        deadline = time.monotonic() + DEADLINE_S
        while time.monotonic() < deadline:
            self.loop.cycle()
            self.recordings.serve()
            message = self.bus_end.receive_nowait()
            while message is not None:
                if message["kind"] == "reply" and message["id"] == request_id:
                    return message
                message = self.bus_end.receive_nowait()
        raise AssertionError(f"no reply to record {action} within {DEADLINE_S} s")

    def close(self) -> None:
        self.system.hal.close()


def recorded_run(tmp_path: Path, cycles: int, label: str = "", **sections) -> tuple[Path, Run]:
    """A state directory under tmp_path with one run of `cycles` RUNNING, started and stopped
    over the link, and that run."""
    desk = Desk(tmp_path, **sections)
    try:
        assert desk.record("start", label=label)["ok"]
        desk.loop.arm_and_start()
        run_cycles(desk.loop, cycles)
        stopped = desk.record("stop")
    finally:
        desk.close()
    assert stopped["ok"], stopped
    return desk.state_dir, find_run(desk.state_dir, stopped["run"]["id"])
